"""Gaussians, angle wrapping and floors shared by every lobe (usdhair.shading.lobes)."""

import math

import numpy as np
import pytest

from usdhair.shading import layout
from usdhair.shading.lobes import (
    COS2_THETA_D_FLOOR,
    floored_width,
    g_unit_area,
    g_unit_height,
    inv_cos2_theta_d,
    wrap_angle,
)

FLOOR = layout.ROUGHNESS_FLOOR


def test_roughness_floor_is_half_a_degree():
    assert FLOOR == pytest.approx(math.radians(0.5), rel=1e-15)


@pytest.mark.parametrize("beta", [0.0, 1e-9, -0.3, float("nan"), FLOOR, 0.01, 0.2, 1.0, 3.0])
def test_unit_height_peak_is_one_whatever_the_width(beta):
    assert g_unit_height(beta, 0.0) == 1.0


@pytest.mark.parametrize("beta", [FLOOR, 0.05, 0.4, 2.0])
def test_unit_height_is_the_gaussian_of_that_width(beta):
    # One and two standard deviations out: exp(-1/2), exp(-2).
    assert g_unit_height(beta, beta) == pytest.approx(math.exp(-0.5), rel=1e-14)
    assert g_unit_height(beta, -2.0 * beta) == pytest.approx(math.exp(-2.0), rel=1e-14)


@pytest.mark.parametrize("beta", [0.0, 1e-7, -1.0, float("nan")])
def test_widths_below_the_floor_act_as_the_floor(beta):
    assert floored_width(beta) == FLOOR
    assert g_unit_height(beta, FLOOR) == pytest.approx(math.exp(-0.5), rel=1e-14)
    assert g_unit_area(beta, 0.0) == pytest.approx(1.0 / (FLOOR * math.sqrt(2 * math.pi)), rel=1e-14)


@pytest.mark.parametrize("beta", [1e-6, FLOOR, 0.07, 0.5])
def test_unit_area_integrates_to_one(beta):
    b = max(beta, FLOOR)
    x = np.linspace(-12.0 * b, 12.0 * b, 4001)
    y = np.array([g_unit_area(beta, xi) for xi in x])
    assert np.trapezoid(y, x) == pytest.approx(1.0, abs=1e-9)


def test_gaussians_vanish_not_nan_far_away():
    for x in (1e3, -1e300, math.inf):
        assert g_unit_height(FLOOR, x) == 0.0
        assert g_unit_area(0.0, x) == 0.0


def test_wrap_angle_range_and_congruence():
    rng = np.random.default_rng(1)
    xs = np.concatenate(
        [
            rng.uniform(-60.0, 60.0, 2000),
            [
                0.0,
                math.pi,
                -math.pi,
                3 * math.pi,
                -3 * math.pi,
                2 * math.pi,
                -2 * math.pi,
                math.pi + 1e-15,
                -math.pi + 1e-300,
                1e-300 - math.pi,
            ],
        ]
    )
    for x in xs:
        w = wrap_angle(x)
        assert -math.pi < w <= math.pi
        turns = (x - w) / (2 * math.pi)
        assert abs(turns - round(turns)) < 1e-12


def test_wrap_angle_edges():
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi, abs=1e-15)
    assert wrap_angle(-0.5) == -0.5
    assert wrap_angle(7.0) == pytest.approx(7.0 - 2 * math.pi, abs=1e-15)


def test_cos2_theta_d_floor():
    assert inv_cos2_theta_d(0.0) == 1.0
    assert inv_cos2_theta_d(math.pi / 3) == pytest.approx(4.0, rel=1e-14)
    assert inv_cos2_theta_d(math.pi / 2) == pytest.approx(1.0 / COS2_THETA_D_FLOOR, rel=1e-14)
    assert inv_cos2_theta_d(-math.pi / 2) == pytest.approx(1.0 / COS2_THETA_D_FLOOR, rel=1e-14)
