"""Dual-scattering tables on the energy-normalized artist function (docs/model.md).

Zinke, Yuksel, Weber & Keyser, "Dual Scattering Approximation for Fast Multiple
Scattering in Hair", SIGGRAPH 2008, sec. 4-5, computed as in Sadeghi et al. 2010, sec. 5,
from the *normalized* multiple-scattering set: for each incident inclination θ

    ρ(θ) = ∫ f′s(ωi, ωr) cos θr dωr,   dω = cos θ dθ dφ,   f′s_norm = f′s / max_rgb ρ(θ).

What is tabulated, per parameter set and per θ on ``n_theta`` uniform samples of
[−π/2, π/2] (arrays ``(m, n_theta, ...)``, RGB last where the quantity is colored):

- ``af``, ``ab``: energy fractions of f′s_norm into the front (|φ| > π/2) and back
  half; af + ab = 1 for the brightest channel; ``af`` is clamped to ``AF_MAX``.
- ``alpha_f``, ``beta2_f``, ``alpha_b``, ``beta2_b``: lobe shifts and variances
  (in θh) averaged with weights equal to each lobe's share of af (resp. ab).
- ``A_b``, ``delta_b``, ``sigma_b``: Zinke's backscatter energy, shift and width,
  exactly docs/model.md's formulas (``delta_b`` clamped to [−π/2, π/2]).
- ``ng``: NG_X(θ) = (2/π)∫_{π/2}^{π} N′X(φ) dφ per lobe X (R, TT, TRT, G).
- ``fs_energy``: 2π · wX,c · NG_X · ∫M′X cos θr/cos²θd dθr / max_rgb ρ(θ): the energy
  ∫ fs_X cos θr dωr that lobe X carries in fs_scatter (NG_X is constant in φ).
- ``lobe_norm``: one table shared by every set (it holds no artist parameter) that
  normalizes a longitudinal Gaussian lobe numerically (see ``normalized_lobe``); used for
  the backscatter lobe and for the broadened fs_scatter lobes.

How the integrals are done (figures and the reasons in docs/dual_scattering.md):
every artist lobe is separable, f′X = wX · M′X(θh) · N′X(φ) / cos²θd (artist.py), so
ρ and the lobe fractions are products of a longitudinal integral (per θ) and an
azimuthal one (per set), both taken with artist.py's own m_prime / n_prime /
lobe_weight, never a copy of the formulas. Longitudinal: composite Gauss–Legendre in
θh with break points at the lobe's centre ± 0, 3, 8 widths (narrow lobes, down to the
0.5° floor, are never stepped over) and at the kinks of the cos²θd clamp. Azimuthal:
composite Gauss–Legendre on uniform 1.4° panels, split exactly at |φ| = π/2. Glints: each
strand shifts Gangle by s ~ U[−v, v] (artist.glint_shift); tables describe the
*average* strand of the set, i.e. N′G is averaged over that distribution (composite
Gauss–Legendre in s), since light that crosses many hairs sees many shifts. The shading
strand's own shift still drives its direct glints.

Degenerate sets stay finite: a θ where the set scatters no energy at all (max ρ
underflows, e.g. every lobe pushed to ±90° with the floor width) copies the nearest θ
that does; an all-black set gives all-zero tables (no multiple scattering).
"""

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from usdhair import precomputed
from usdhair.shading import layout as L
from usdhair.shading.artist import N_COMPONENTS, G, lobe_offset_width, lobe_weight, m_prime, n_prime
from usdhair.shading.lobes import COS2_THETA_D_FLOOR, PI, SQRT_TWO_PI, floored_width, inv_cos2_theta_d

HALF_PI = 0.5 * math.pi

# Table resolution, chosen by measuring interpolation error (docs/dual_scattering.md).
N_THETA = 181
# Zinke 2008 eq. 6 and docs/model.md: keep af below 1 so 1/(1 − af²) stays finite.
AF_MAX = 0.99
# max_rgb ρ at or below this counts as "scatters nothing" (guards 0/0).
RHO_TINY = 1e-250

# Quadrature (measured in docs/dual_scattering.md): Gauss-Legendre order per panel for
# θh, the largest θh panel, azimuthal panels per half circle (π/2 / 64 = 1.4°, under
# three times the 0.5° width floor) with their order, and glint-shift panels.
GL_ORDER_THETA = 12
MAX_PANEL_THETA = 0.25
N_PANELS_PHI = 64
GL_ORDER_PHI = 4
N_PANELS_SHIFT = 48
GL_ORDER_SHIFT = 2
# |θd| where lobes.inv_cos2_theta_d starts clamping: the integrand has a kink there.
THETA_D_KINK = math.acos(math.sqrt(COS2_THETA_D_FLOOR))
N_BREAKS = 9

# Backscatter-lobe normalization table axes: θi and the lobe's centre as a θr direction
# t ∈ [−π/2, π/2], both sampled as (π/2)·sin(πs/2) for s uniform (dense near the poles,
# where the solid angle and the cos²θd clamp make the normalization change fastest); log σ.
NORM_N_THETA = 49
NORM_N_T = 161
NORM_N_SIGMA = 49
NORM_SIGMA_MAX = PI


def gauss_legendre(order):
    """Nodes and weights on [−1, 1] (numpy's leggauss)."""
    x, w = np.polynomial.legendre.leggauss(order)
    return np.ascontiguousarray(x, np.float64), np.ascontiguousarray(w, np.float64)


# --- integrals --------------------------------------------------------------------


@njit(cache=True, fastmath=False)
def _panel_breaks(center, width, theta_i, lo, hi, out):
    """Sorted break points in θh: lo, hi, the lobe's center ± (0, 3, 8)·width, and the
    two kinks where the cos²θd clamp starts (θh = θi ± acos(√floor)), clipped to [lo, hi]."""
    offsets = (-8.0, -3.0, 0.0, 3.0, 8.0)
    out[0] = lo
    for k in range(5):
        out[k + 1] = center + offsets[k] * width
    out[6] = theta_i - THETA_D_KINK
    out[7] = theta_i + THETA_D_KINK
    out[8] = hi
    for k in range(1, 8):
        out[k] = min(max(out[k], lo), hi)
    out.sort()


@njit(cache=True, fastmath=False)
def _longitudinal_integrand(p, lobe, theta_i, theta_h):
    """M′X(θh) · cos²θr / cos²θd at θr = 2θh − θi (the dθr = 2 dθh is applied by the caller)."""
    c = math.cos(2.0 * theta_h - theta_i)
    return m_prime(p, lobe, theta_h) * c * c * inv_cos2_theta_d(theta_h - theta_i)


@njit(cache=True, fastmath=False)
def theta_h_quadrature(center, width, theta_i, gl_x, gl_w):
    """Composite Gauss–Legendre nodes in θh over the θh that θi reaches (θr ∈ [−π/2, π/2]),
    panels split at ``_panel_breaks`` and at most MAX_PANEL_THETA long. Returns (nodes,
    weights, count); the weights include dθr = 2 dθh, so Σ w·F(θh) = ∫ F dθr."""
    lo = 0.5 * (theta_i - HALF_PI)
    hi = 0.5 * (theta_i + HALF_PI)
    breaks = np.empty(N_BREAKS)
    _panel_breaks(center, width, theta_i, lo, hi, breaks)
    order = gl_x.shape[0]
    capacity = (N_BREAKS + int(HALF_PI / MAX_PANEL_THETA) + 1) * order
    nodes = np.empty(capacity)
    weights = np.empty(capacity)
    count = 0
    for b in range(N_BREAKS - 1):
        a0 = breaks[b]
        length = breaks[b + 1] - a0
        if length <= 0.0:
            continue
        n_sub = int(math.ceil(length / MAX_PANEL_THETA))
        h = length / n_sub
        for sub in range(n_sub):
            mid = a0 + (sub + 0.5) * h
            for q in range(order):
                nodes[count] = mid + 0.5 * h * gl_x[q]
                weights[count] = gl_w[q] * h  # 0.5·h (panel) × 2 (dθr = 2 dθh)
                count += 1
    return nodes, weights, count


@njit(cache=True, fastmath=False)
def longitudinal_integral(p, lobe, theta_i, gl_x, gl_w):
    """∫ M′X(θh) cos²θr / cos²θd dθr over θr ∈ [−π/2, π/2] for incidence θi."""
    alpha, beta = lobe_offset_width(p, lobe)
    nodes, weights, count = theta_h_quadrature(alpha, beta, theta_i, gl_x, gl_w)
    total = 0.0
    for k in range(count):
        total += weights[k] * _longitudinal_integrand(p, lobe, theta_i, nodes[k])
    return total


@njit(cache=True, fastmath=False)
def _half_circle_integrals(p, lobe, shift, gl_x, gl_w, n_panels):
    """(2∫_{π/2}^{π} N′X dφ, 2∫_0^{π/2} N′X dφ): front and back, both signs of φ."""
    h = HALF_PI / n_panels
    back = 0.0
    front = 0.0
    for k in range(n_panels):
        for q in range(gl_x.shape[0]):
            x = (k + 0.5 + 0.5 * gl_x[q]) * h
            back += gl_w[q] * n_prime(p, lobe, x, shift)
            front += gl_w[q] * n_prime(p, lobe, x + HALF_PI, shift)
    return front * h, back * h  # 2 (both signs) x h/2 (Gauss-Legendre Jacobian)


@njit(cache=True, fastmath=False)
def azimuthal_integrals(p, gl_x, gl_w, n_panels, sx, sw, n_shift_panels, front, back):
    """front[X], back[X] = shift-averaged 2∫ N′X dφ over |φ| > π/2 and |φ| < π/2.

    Only the glint lobe takes the per-strand shift (artist.n_prime); it is averaged
    over s ~ U[−v, v] by composite Gauss-Legendre in s."""
    v = abs(float(p[L.G_VARIATION]))
    for lobe in range(N_COMPONENTS):
        if lobe != G or v < 1e-9:
            front[lobe], back[lobe] = _half_circle_integrals(p, lobe, 0.0, gl_x, gl_w, n_panels)
            continue
        h = 2.0 * v / n_shift_panels
        f_sum = 0.0
        b_sum = 0.0
        for k in range(n_shift_panels):
            for q in range(sx.shape[0]):
                s = -v + (k + 0.5 + 0.5 * sx[q]) * h
                f, b = _half_circle_integrals(p, lobe, s, gl_x, gl_w, n_panels)
                f_sum += sw[q] * f
                b_sum += sw[q] * b
        front[lobe] = 0.5 * f_sum / n_shift_panels  # mean over s: Σ w/2 / panels
        back[lobe] = 0.5 * b_sum / n_shift_panels


# --- one parameter set --------------------------------------------------------------


@njit(cache=True, fastmath=False)
def _weighted_mean(weights, values):
    total = 0.0
    acc = 0.0
    for x in range(weights.shape[0]):
        total += weights[x]
        acc += weights[x] * values[x]
    return acc / total if total > 0.0 else 0.0


@njit(cache=True, fastmath=False)
def backscatter_terms(af, ab, alpha_f, alpha_b, beta2_f, beta2_b, db):
    """(A_b, Δb, σ̄b) from Zinke 2008 eqs. 6, 8 (as written in docs/model.md); af ≤ AF_MAX.

    docs/model.md follows Zinke as printed: the cube in A_b's second denominator, the 3 under
    σ̄b's second root, and σ̄b's denominator ab + ab³(2β̄f + 3β̄b)."""
    af = min(max(af, 0.0), AF_MAX)
    ab = max(ab, 0.0)
    af2 = af * af
    ab2 = ab * ab
    one = 1.0 - af2
    a_b = ab * af2 / one + ab * ab2 * af2 / (one * one * one)
    delta = alpha_b * (1.0 - 2.0 * ab2 / (one * one)) + alpha_f * (2.0 * one * one + 4.0 * af2 * ab2) / (
        one * one * one
    )
    delta = min(max(delta, -HALF_PI), HALF_PI)  # θh cannot leave [−π/2, π/2]
    bf2 = max(beta2_f, 0.0)
    bb2 = max(beta2_b, 0.0)
    root1 = math.sqrt(2.0 * bf2 + bb2)
    root3 = math.sqrt(2.0 * bf2 + 3.0 * bb2)
    den = ab + ab * ab2 * (2.0 * math.sqrt(bf2) + 3.0 * math.sqrt(bb2))
    if den > 1e-300:
        ratio = (ab * root1 + ab * ab2 * root3) / den
    else:
        ratio = root1  # the limit ab → 0
    return a_b, delta, (1.0 + db * af2) * ratio


@njit(cache=True, fastmath=False)
def build_set_kernel(
    p,
    db,
    theta,
    gl_x,
    gl_w,
    px,
    pw,
    n_phi_panels,
    sx,
    sw,
    n_shift_panels,
    rho_max,
    lobe_af,
    lobe_ab,
    af,
    ab,
    alpha_f,
    beta2_f,
    alpha_b,
    beta2_b,
    a_b,
    delta_b,
    sigma_b,
    ng,
    fs_energy,
):
    """Fill the tables of one set ``p`` (float64 row) with backward density ``db``.

    Output arrays are (n_theta, …) slices of the (m, n_theta, …) tables."""
    n_theta = theta.shape[0]
    front = np.empty(N_COMPONENTS)
    back = np.empty(N_COMPONENTS)
    azimuthal_integrals(p, px, pw, n_phi_panels, sx, sw, n_shift_panels, front, back)
    alphas = np.empty(N_COMPONENTS)
    betas2 = np.empty(N_COMPONENTS)
    weights = np.empty((N_COMPONENTS, 3))
    for x in range(N_COMPONENTS):
        a, b = lobe_offset_width(p, x)
        alphas[x] = a
        betas2[x] = b * b
        for c in range(3):
            weights[x, c] = lobe_weight(p, x, c)

    valid = np.zeros(n_theta, np.bool_)
    im = np.empty(N_COMPONENTS)
    for j in range(n_theta):
        for x in range(N_COMPONENTS):
            im[x] = longitudinal_integral(p, x, theta[j], gl_x, gl_w)
        rho = 0.0
        for c in range(3):
            total = 0.0
            for x in range(N_COMPONENTS):
                total += weights[x, c] * im[x] * (front[x] + back[x])
            rho = max(rho, total)
        rho_max[j] = rho
        valid[j] = rho > RHO_TINY
        inv = 1.0 / rho if valid[j] else 0.0
        for x in range(N_COMPONENTS):
            ng[j, x] = front[x] / PI  # (2/π)∫_{π/2}^{π} N′X = front/π (front counts ±φ)
            for c in range(3):
                lobe_af[j, x, c] = weights[x, c] * im[x] * front[x] * inv
                lobe_ab[j, x, c] = weights[x, c] * im[x] * back[x] * inv
                fs_energy[j, x, c] = 2.0 * PI * weights[x, c] * ng[j, x] * im[x] * inv

    # θ that scatters nothing: copy the nearest θ that does (ties → the lower one).
    any_valid = False
    for j in range(n_theta):
        any_valid = any_valid or valid[j]
    if any_valid:
        for j in range(n_theta):
            if valid[j]:
                continue
            best = -1
            for d in range(1, n_theta):
                if j - d >= 0 and valid[j - d]:
                    best = j - d
                    break
                if j + d < n_theta and valid[j + d]:
                    best = j + d
                    break
            lobe_af[j] = lobe_af[best]
            lobe_ab[j] = lobe_ab[best]
            fs_energy[j] = fs_energy[best]

    wf = np.empty(N_COMPONENTS)
    wb = np.empty(N_COMPONENTS)
    for j in range(n_theta):
        for c in range(3):
            f_sum = 0.0
            b_sum = 0.0
            for x in range(N_COMPONENTS):
                f_sum += lobe_af[j, x, c]
                b_sum += lobe_ab[j, x, c]
            # A channel with no energy borrows the channel-summed weights, so its
            # shifts/variances stay those of the set (they multiply a zero anyway).
            for x in range(N_COMPONENTS):
                wf[x] = (
                    lobe_af[j, x, c]
                    if f_sum > 0.0
                    else lobe_af[j, x, 0] + lobe_af[j, x, 1] + lobe_af[j, x, 2]
                )
                wb[x] = (
                    lobe_ab[j, x, c]
                    if b_sum > 0.0
                    else lobe_ab[j, x, 0] + lobe_ab[j, x, 1] + lobe_ab[j, x, 2]
                )
            af[j, c] = min(f_sum, AF_MAX)
            ab[j, c] = b_sum
            alpha_f[j, c] = _weighted_mean(wf, alphas)
            beta2_f[j, c] = _weighted_mean(wf, betas2)
            alpha_b[j, c] = _weighted_mean(wb, alphas)
            beta2_b[j, c] = _weighted_mean(wb, betas2)
            a_b[j, c], delta_b[j, c], sigma_b[j, c] = backscatter_terms(
                af[j, c], ab[j, c], alpha_f[j, c], alpha_b[j, c], beta2_f[j, c], beta2_b[j, c], db
            )


# --- backscatter-lobe normalization (one table for every set) ----------------------


@njit(cache=True, fastmath=False)
def pole_angle_from_s(s):
    """Angle in [−π/2, π/2] (θi or the lobe-centre direction t) for the table coordinate s ∈ [−1, 1]."""
    return HALF_PI * math.sin(HALF_PI * s)


@njit(cache=True, fastmath=False)
def pole_s_from_angle(t):
    x = min(max(t / HALF_PI, -1.0), 1.0)
    return math.asin(x) / HALF_PI


@njit(cache=True, fastmath=False)
def lobe_integral(theta_i, center, sigma, gl_x, gl_w):
    """Z = ∫ g(σ, θh − c) / cos²θd · cos θr dωr over the sphere (g unit area), for incidence θi.

    The lobe is constant in φ (2π); θr = 2θh − θi so dθr = 2 dθh."""
    nodes, weights, count = theta_h_quadrature(center, sigma, theta_i, gl_x, gl_w)
    total = 0.0
    for k in range(count):
        th = nodes[k]
        x = (th - center) / sigma
        c = math.cos(2.0 * th - theta_i)
        total += weights[k] * math.exp(-0.5 * x * x) * c * c * inv_cos2_theta_d(th - theta_i)
    return 2.0 * PI * total / (sigma * SQRT_TWO_PI)


@njit(cache=True, fastmath=False)
def _lobe_norm_kernel(gl_x, gl_w, out):
    n_i, n_t, n_s = out.shape
    log_lo = math.log(L.ROUGHNESS_FLOOR)
    log_hi = math.log(NORM_SIGMA_MAX)
    for a in range(n_i):
        theta_i = pole_angle_from_s(-1.0 + 2.0 * a / (n_i - 1))
        for b in range(n_t):
            t = pole_angle_from_s(-1.0 + 2.0 * b / (n_t - 1))
            center = 0.5 * (t + theta_i)
            for k in range(n_s):
                sigma = math.exp(log_lo + (log_hi - log_lo) * k / (n_s - 1))
                z = lobe_integral(theta_i, center, sigma, gl_x, gl_w)
                out[a, b, k] = math.log(max(z, 1e-300))


_LOBE_NORM = {}


def lobe_norm_table(n_theta=NORM_N_THETA, n_t=NORM_N_T, n_sigma=NORM_N_SIGMA):
    """log Z on the (θi, t, log σ) grid; computed once per shape and kept on disk with the
    kernels (``usdhair.precomputed``), so a render process reads it instead of 2 s of
    quadrature."""
    key = (n_theta, n_t, n_sigma)
    if key not in _LOBE_NORM:

        def compute():
            out = np.empty(key)
            gl_x, gl_w = gauss_legendre(GL_ORDER_THETA)
            _lobe_norm_kernel(gl_x, gl_w, out)
            return out

        out = precomputed.load_or_compute("lobe_norm", key, compute)
        out.setflags(write=False)
        _LOBE_NORM[key] = out
    return _LOBE_NORM[key]


@njit(cache=True, fastmath=False)
def axis(x, n):
    """(i, frac) of x ∈ [0, n−1] for linear interpolation, clamped (NaN → 0)."""
    if not x > 0.0:
        return 0, 0.0
    if x >= n - 1:
        return n - 2, 1.0
    i = int(x)
    return i, x - i


@njit(cache=True, fastmath=False)
def pole_coordinate(angle, n):
    """(index, frac) of θi or t on a lobe-norm table axis of n samples."""
    return axis(0.5 * (pole_s_from_angle(angle) + 1.0) * (n - 1), n)


@njit(cache=True, fastmath=False)
def sigma_coordinate(sigma, n):
    """(index, frac) of a width on the lobe-norm table's log σ axis; σ already in range."""
    log_lo = math.log(L.ROUGHNESS_FLOOR)
    return axis((math.log(sigma) - log_lo) / (math.log(NORM_SIGMA_MAX) - log_lo) * (n - 1), n)


@njit(cache=True, fastmath=False)
def _trilinear(table, i, fi, j, fj, k, fk):
    acc = 0.0
    for di in range(2):
        wi = fi if di else 1.0 - fi
        for dj in range(2):
            wj = fj if dj else 1.0 - fj
            row = table[i + di, j + dj]
            acc += wi * wj * ((1.0 - fk) * row[k] + fk * row[k + 1])
    return acc


@njit(cache=True, fastmath=False)
def lobe_log_norm(table, theta_i, t, sigma):
    """Trilinear log Z at (θi, lobe-centre direction t, σ), inputs clamped to the grid."""
    n_i, n_t, n_s = table.shape
    i, fi = pole_coordinate(theta_i, n_i)
    j, fj = pole_coordinate(t, n_t)
    k, fk = sigma_coordinate(min(max(sigma, L.ROUGHNESS_FLOOR), NORM_SIGMA_MAX), n_s)
    return _trilinear(table, i, fi, j, fj, k, fk)


@njit(cache=True, fastmath=False)
def lobe_center(center, theta_i):
    """The centre clamped to the θh that incidence θi can reach (θr ∈ [−π/2, π/2])."""
    return min(max(center, 0.5 * (theta_i - HALF_PI)), 0.5 * (theta_i + HALF_PI))


@njit(cache=True, fastmath=False)
def lobe_width(sigma):
    """A lobe width floored (lobes.floored_width) and capped to the table's range."""
    return min(floored_width(sigma), NORM_SIGMA_MAX)


@njit(cache=True, fastmath=False)
def normalized_lobe_at(table, energy, s, c, theta_h, inv_c2, i, fi, j, fj):
    """``normalized_lobe`` with the width ``s`` (from ``lobe_width``), the centre ``c``
    (from ``lobe_center``) and the table coordinates of θi (i, fi) and of t = 2c − θi
    (j, fj) already computed, for loops that share them."""
    k, fk = sigma_coordinate(s, table.shape[2])
    x = (theta_h - c) / s
    return (
        energy * inv_c2 / (s * SQRT_TWO_PI) * math.exp(-0.5 * x * x - _trilinear(table, i, fi, j, fj, k, fk))
    )


@njit(cache=True, fastmath=False)
def normalized_lobe(table, energy, sigma, center, theta_i, theta_h, inv_c2):
    """``energy · g(σ, θh − c) / (cos²θd · Z)``, constant in φ, so that its
    ∫ … cos θr dωr over the sphere is ``energy`` exactly (up to the table's interpolation).

    The backscatter lobe uses it in place of Zinke's printed 2/(π cos²θd) (docs/model.md: not to
    be trusted in our measure), fs_scatter for its broadened lobes. The centre is clamped to
    the θh this θi can reach, so a lobe pushed off the sphere (offsets near ±90°) piles up
    at the pole instead of being normalized from a vanishing tail."""
    c = lobe_center(center, theta_i)
    i, fi = pole_coordinate(theta_i, table.shape[0])
    j, fj = pole_coordinate(2.0 * c - theta_i, table.shape[1])
    return normalized_lobe_at(table, energy, lobe_width(sigma), c, theta_h, inv_c2, i, fi, j, fj)


# --- table lookup helpers (also for the trace layer) ------------------------------


@njit(cache=True, fastmath=False)
def theta_coordinate(n_theta, theta):
    """(i, frac) of θ on the uniform grid of [−π/2, π/2], clamped (NaN → the first sample)."""
    return axis((theta + HALF_PI) / PI * (n_theta - 1), n_theta)


@njit(cache=True, fastmath=False)
def lerp_rgb(table, set_index, i, frac, channel):
    """Linear interpolation of table[set, θ, channel] between samples i and i + 1."""
    return (1.0 - frac) * table[set_index, i, channel] + frac * table[set_index, i + 1, channel]


@njit(cache=True, fastmath=False)
def interp_rgb(table, set_index, theta, out):
    """out[c] = table[set_index](θ) for a (m, n_theta, 3) table (e.g. shadow af, β̄f²)."""
    i, frac = theta_coordinate(table.shape[1], theta)
    for c in range(3):
        out[c] = lerp_rgb(table, set_index, i, frac, c)


# --- tables for many sets -------------------------------------------------------------


class DualTables(NamedTuple):
    """Dual-scattering tables of m parameter sets (leading axis), θ on ``theta``."""

    theta: np.ndarray  # (n_theta,) uniform on [−π/2, π/2]
    rows: np.ndarray  # (m, SINGLE_SIZE) the sets' multiple-scattering rows
    db: np.ndarray  # (m,) backward density d_b each set was built with
    rho_max: np.ndarray  # (m, n_theta) max_rgb ρ(θ) of the unnormalized set
    lobe_af: np.ndarray  # (m, n_theta, 4, 3) each lobe's share of af (normalized)
    lobe_ab: np.ndarray  # (m, n_theta, 4, 3) each lobe's share of ab (normalized)
    af: np.ndarray  # (m, n_theta, 3) clamped to AF_MAX
    ab: np.ndarray  # (m, n_theta, 3)
    alpha_f: np.ndarray  # (m, n_theta, 3) radians (θh shift)
    beta2_f: np.ndarray  # (m, n_theta, 3) radians²
    alpha_b: np.ndarray  # (m, n_theta, 3)
    beta2_b: np.ndarray  # (m, n_theta, 3)
    A_b: np.ndarray  # (m, n_theta, 3)
    delta_b: np.ndarray  # (m, n_theta, 3) radians
    sigma_b: np.ndarray  # (m, n_theta, 3) radians
    ng: np.ndarray  # (m, n_theta, 4) NG_X
    fs_energy: np.ndarray  # (m, n_theta, 4, 3) energy of lobe X in fs_scatter
    lobe_alpha: np.ndarray  # (m, 4) αX of each set
    lobe_beta: np.ndarray  # (m, 4) βX of each set (floored)
    lobe_norm: np.ndarray  # (NORM_N_THETA, NORM_N_T, NORM_N_SIGMA) log Z, shared


_PER_THETA_FIELDS = (
    "rho_max",
    "lobe_af",
    "lobe_ab",
    "af",
    "ab",
    "alpha_f",
    "beta2_f",
    "alpha_b",
    "beta2_b",
    "A_b",
    "delta_b",
    "sigma_b",
    "ng",
    "fs_energy",
)
_PER_THETA_SHAPES = {"rho_max": (), "lobe_af": (4, 3), "lobe_ab": (4, 3), "ng": (4,), "fs_energy": (4, 3)}


def theta_grid(n_theta=N_THETA):
    if n_theta < 2:
        raise ValueError("n_theta must be at least 2")
    return np.linspace(-HALF_PI, HALF_PI, n_theta)


def build_one_set(row, db, n_theta=N_THETA, quadrature=None):
    """Tables of one set as a dict of arrays with no set axis.

    ``quadrature``: optional dict overriding GL_ORDER_THETA, GL_ORDER_PHI, N_PANELS_PHI,
    GL_ORDER_SHIFT, N_PANELS_SHIFT (used to measure convergence)."""
    q = dict(
        GL_ORDER_THETA=GL_ORDER_THETA,
        GL_ORDER_PHI=GL_ORDER_PHI,
        N_PANELS_PHI=N_PANELS_PHI,
        GL_ORDER_SHIFT=GL_ORDER_SHIFT,
        N_PANELS_SHIFT=N_PANELS_SHIFT,
    )
    q.update(quadrature or {})
    row = np.ascontiguousarray(row, np.float64)
    if row.shape != (L.SINGLE_SIZE,):
        raise ValueError(f"a multiple-scattering row has {L.SINGLE_SIZE} values")
    theta = theta_grid(n_theta)
    out = {name: np.zeros((n_theta,) + _PER_THETA_SHAPES.get(name, (3,))) for name in _PER_THETA_FIELDS}
    gl_x, gl_w = gauss_legendre(q["GL_ORDER_THETA"])
    px, pw = gauss_legendre(q["GL_ORDER_PHI"])
    sx, sw = gauss_legendre(q["GL_ORDER_SHIFT"])
    build_set_kernel(
        row,
        float(db),
        theta,
        gl_x,
        gl_w,
        px,
        pw,
        int(q["N_PANELS_PHI"]),
        sx,
        sw,
        int(q["N_PANELS_SHIFT"]),
        *(out[n] for n in _PER_THETA_FIELDS),
    )
    alpha = np.empty(4)
    beta = np.empty(4)
    for x in range(4):
        alpha[x], beta[x] = lobe_offset_width(row, x)
    out["lobe_alpha"] = alpha
    out["lobe_beta"] = beta
    return out


def set_key(row, db, n_theta=N_THETA):
    """Cache key: the exact bytes of the float64 row and d_b, and the resolution."""
    return (
        np.ascontiguousarray(row, np.float64).tobytes()
        + np.float64(db).tobytes()
        + np.int64(n_theta).tobytes()
    )


class TableCache:
    """Per-set tables keyed by row bytes, so a re-render after an edit rebuilds only
    the sets whose parameters changed. ``builds`` counts sets actually computed."""

    def __init__(self, max_entries=4096):
        self.max_entries = max_entries
        self._entries = {}
        self.builds = 0

    def get(self, row, db, n_theta=N_THETA):
        key = set_key(row, db, n_theta)
        entry = self._entries.get(key)
        if entry is None:
            entry = build_one_set(row, db, n_theta)
            self.builds += 1
            if len(self._entries) >= self.max_entries:
                self._entries.pop(next(iter(self._entries)))  # oldest first
            self._entries[key] = entry
        return entry

    def clear(self):
        self._entries.clear()


class TableSettings(NamedTuple):
    """How finely tables are built: the session's default is None (these defaults, cached);
    other settings measure convergence (``RenderOptions.dual_tables``, bench/)."""

    n_theta: int = N_THETA
    quadrature: dict | None = None  # overrides of build_one_set's quadrature orders
    lobe_norm_grid: tuple | None = None  # (n_theta, n_t, n_sigma) of lobe_norm_table


def build_tables(
    ms_single_rows, backward_density, cache=None, n_theta=N_THETA, quadrature=None, lobe_norm_grid=None
):
    """DualTables for m sets: rows (m, SINGLE_SIZE), backward densities (m,).

    ``cache``: a TableCache to reuse sets already built (None: build all; it holds
    default-quadrature sets only). ``quadrature``, ``lobe_norm_grid``: see TableSettings."""
    rows = np.ascontiguousarray(ms_single_rows, np.float64)
    if rows.ndim != 2 or rows.shape[1] != L.SINGLE_SIZE:
        raise ValueError(f"ms_single_rows must have shape (m, {L.SINGLE_SIZE})")
    db = np.ascontiguousarray(backward_density, np.float64).reshape(-1)
    if db.shape != (rows.shape[0],):
        raise ValueError("backward_density must have one value per set")
    if cache is not None and quadrature:
        raise ValueError("the table cache holds default-quadrature sets only")
    m = rows.shape[0]
    per_set = [
        cache.get(rows[s], db[s], n_theta)
        if cache is not None
        else build_one_set(rows[s], db[s], n_theta, quadrature=quadrature)
        for s in range(m)
    ]
    fields = {}
    for name in _PER_THETA_FIELDS + ("lobe_alpha", "lobe_beta"):
        tail = (4,) if name in ("lobe_alpha", "lobe_beta") else (n_theta,) + _PER_THETA_SHAPES.get(name, (3,))
        stack = np.empty((m,) + tail)
        for s in range(m):
            stack[s] = per_set[s][name]
        fields[name] = stack
    lobe_norm = lobe_norm_table(*lobe_norm_grid) if lobe_norm_grid else lobe_norm_table()
    return DualTables(
        theta=theta_grid(n_theta), rows=rows.copy(), db=db.copy(), lobe_norm=lobe_norm, **fields
    )


def shadow_tables(tables):
    """(af_table, beta2_table), each (m, n_theta, 3) float64, for the shadow paths:
    Tf = Π_k af(θk) and σ̄f² = Σ_k β̄f²(θk) over the hairs a shadow path crosses
    (interpolate with ``interp_rgb``; ``af`` ≤ AF_MAX so log af is finite unless a
    channel is black, where it is −inf and Tf = 0 as it should)."""
    return np.ascontiguousarray(tables.af), np.ascontiguousarray(tables.beta2_f)
