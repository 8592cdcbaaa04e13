"""The photon estimator (``--ms photons``) on a slab of real fibres in USD against the
independent slab Monte Carlo (issue 9's slab test; the full measurement is
bench/bench_photon_slab.py, its table and method in its docstring).

The Monte Carlo is tests/test_dual.py's medium (parallel fibres, unit optical depth per
unit length across them, the set's normalized fibre function) with a point estimate of
the radiance toward each camera at every event (``bench_photon_slab.slab_radiance_mc``);
the render is a slab of random fibres of radius ℓ/40 at the density of one free path per
unit length, a distant light of irradiance 1 and orthographic cameras on the slab's
central region. The compared quantity is the mean over the image of volumeDiffuse +
volumeTransmission: light leaving toward the camera after two or more fibre events.
"""

import math
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "bench"))

import bench_photon_slab as bps  # noqa: E402
import test_dual as td  # noqa: E402

# Measured (bench_photon_slab.py, 2 renders x 400 000 photons, 4 spp, 32^2, light +20/60 deg):
# photons / MC of vD + vT at depth 2 is 0.975-1.025 per channel over the three looks and
# both sides (standard errors 0.3-1.8 %). The renders here (200 000 photons, 2 spp, 24^2):
# over 48 seeds af0.30 top reads 1.032 / 1.007 / 1.000 (R G B), one render's spread 1.8 %
# in R, so the mean of two seeds is taken and the tolerance is that bias plus three of
# its standard errors (1.3 %). Mutations it catches (measured): knots reading the photons'
# first events read 3.9-11x; volumeDiffuse and volumeTransmission swapped give a vD share
# of 0.18 against the MC's 0.83.
TOLERANCE = 0.075
SEEDS = (0, 1)
VD_SHARE_TOLERANCE = 0.05  # vD / (vD + vT) of the brightest channel, absolute


def _views(n_mu=8, n_az=16):
    """Gauss-Legendre in |ωz| x uniform azimuth over both hemispheres: (views, weights of
    |ωz| dω)."""
    x, w = np.polynomial.legendre.leggauss(n_mu)
    mu, w_mu = 0.5 * (x + 1.0), 0.5 * w
    az = (np.arange(n_az) + 0.5) * 2.0 * math.pi / n_az
    views, weights = [], []
    for sign in (1.0, -1.0):
        for m, wm in zip(mu, w_mu):
            s = math.sqrt(1.0 - m * m)
            for a in az:
                views.append((s * math.cos(a), s * math.sin(a), sign * m))
                weights.append(wm * (2.0 * math.pi / n_az) * m)
    return np.array(views), np.array(weights)


def test_point_estimate_integrates_to_the_slab_monte_carlo():
    """The radiance estimator, integrated over the sphere of views, is the energy of
    tests/test_dual.py's slab Monte Carlo (single and multiple, top and bottom)."""
    mc = bps.SlabMC(bps.look_row(bps.LOOKS["af0.49"]))
    wi = td.direction(math.radians(20), math.radians(60))
    views, weights = _views()
    depth = 1.0
    out, _ = bps.slab_radiance_mc(
        mc.row,
        mc.scene.tables.rho_max[0],
        20_000,
        depth,
        wi,
        views,
        mc.lobe_prob,
        mc.pdf,
        mc.cdf,
        7,
        np.inf,
        np.inf,
    )
    flux = np.zeros((2, 2, 3))
    for side, mask in ((0, views[:, 2] > 0), (1, views[:, 2] < 0)):
        flux[side, 0] = (out[mask, 0] * weights[mask, None]).sum(axis=0)
        flux[side, 1] = ((out[mask, 1] + out[mask, 2]) * weights[mask, None]).sum(axis=0)
    flux /= wi[2]  # per unit incident flux, as slab_monte_carlo
    reference = td.monte_carlo_energy(mc.scene, wi, depth, 200_000, seed=3)
    np.testing.assert_allclose(flux[:, 1], reference[:, 1], rtol=0.04)
    np.testing.assert_allclose(flux[:, 0], reference[:, 0], rtol=0.06)  # narrow lobes, coarse quadrature


@pytest.mark.parametrize(
    "look, side",
    [("af0.30", "top"), ("af0.84", "top"), ("af0.49", "bottom")],
)
def test_photons_match_the_slab_monte_carlo(look, side):
    depth = 2.0
    row = bps.look_row(bps.LOOKS[look])
    mc = bps.SlabMC(row)
    mean, err = bps.mc_with_noise(mc, depth, bps.LIGHT, 600_000, width=bps.width_for(depth))[side]
    expected = mean[1] + mean[2]
    stage = bps.build_slab_stage(row, depth, seed=0, resolution=(24, 24))
    single = vd = vt = 0.0
    for seed in SEEDS:
        seed_single, seed_vd, seed_vt, _ = bps.render_means(
            stage, side, "photons", spp=2, seed=seed, photons=200_000, resolution=(24, 24)
        )
        single = single + seed_single / len(SEEDS)
        vd = vd + seed_vd / len(SEEDS)
        vt = vt + seed_vt / len(SEEDS)
    ratio = (vd + vt) / expected
    print(
        f"{look} {side}: photons / MC {np.round(ratio, 3)} (MC error {np.round(np.hypot(err[1], err[2]) / expected, 3)})"
    )
    assert np.all(np.abs(ratio - 1.0) < TOLERANCE), ratio
    share_mc = mean[1][0] / expected[0]
    share = vd[0] / (vd[0] + vt[0])
    assert abs(share - share_mc) < VD_SHARE_TOLERANCE, (share, share_mc)
    # normalization check: the direct lobes (f′s, not normalized) against the MC's single
    # order times max ρ(θi); real fibres of radius ℓ/40 read 1.06-1.09 at the top (the
    # camera ray's empty band lets more light in: it falls with the radius) and 0.95-1.01
    # at the bottom (bench_photon_slab.py)
    single_ratio = single / mean[0]
    assert np.all((single_ratio > 0.9) & (single_ratio < 1.15)), single_ratio
