"""Kajiya–Kay baseline (usdhair.shading.kajiya)."""

import math

import numpy as np
import pytest

from usdhair.shading import kajiya
from usdhair.shading import layout as L
from usdhair.shading.frame import fiber_angles

D = math.radians


def default_row():
    """The schema's fallback Kajiya–Kay set (radians)."""
    p = np.zeros(L.KK_SIZE, np.float32)
    p[L.KK_DIFFUSE_COLOR : L.KK_DIFFUSE_COLOR + 3] = (0.3, 0.18, 0.1)
    p[L.KK_DIFFUSE_SCALE] = 1.0
    p[L.KK_SPECULAR_COLOR : L.KK_SPECULAR_COLOR + 3] = (1.0, 1.0, 1.0)
    p[L.KK_SPECULAR_SCALE] = 0.5
    p[L.KK_SPECULAR_ROUGHNESS] = D(10)
    p[L.KK_SPECULAR_OFFSET] = D(-5)
    return p


def scalar(theta_i, theta_r, p):
    out = np.empty((2, 3))
    kajiya.eval_components(theta_i, theta_r, p, out)
    return out


def unit(a):
    a = np.asarray(a, np.float64)
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


def test_component_names():
    assert kajiya.COMPONENT_NAMES == ("diffuse", "specular")


def test_rendered_diffuse_is_proportional_to_sin_tangent_light():
    # shade × cos θi (what the integrator applies) must be Kd · sin(u, ωi), with the
    # sine measured here directly as |ωi × u|, for any viewer.
    rng = np.random.default_rng(5)
    k = 200
    wi, wr, tangent = (unit(rng.normal(size=(k, 3))).astype(np.float32) for _ in range(3))
    p = default_row()
    out = kajiya.shade(wi, wr, tangent, np.zeros(k, np.int32), p[None], 0)
    cos_theta_i = np.array([math.cos(fiber_angles(a, b, c)[0]) for a, b, c in zip(wi, wr, tangent)])
    sin_tl = np.linalg.norm(np.cross(wi.astype(np.float64), tangent.astype(np.float64)), axis=1)
    kd = p[L.KK_DIFFUSE_COLOR : L.KK_DIFFUSE_COLOR + 3] * p[L.KK_DIFFUSE_SCALE]
    np.testing.assert_allclose(
        out[:, 0] * cos_theta_i[:, None], sin_tl[:, None] * kd[None, :], rtol=1e-5, atol=1e-7
    )


def test_exponent_mapping():
    for beta in (D(1), D(10), D(30)):
        assert kajiya.specular_exponent(beta) == pytest.approx(1.0 / (4.0 * beta * beta), rel=1e-14)
    floor = L.ROUGHNESS_FLOOR
    assert kajiya.specular_exponent(0.0) == pytest.approx(1.0 / (4.0 * floor * floor), rel=1e-14)


@pytest.mark.parametrize("theta_i", [D(-60), D(0), D(35)])
@pytest.mark.parametrize("offset", [D(-5), D(0), D(8)])
def test_specular_peaks_on_the_shifted_cone(theta_i, offset):
    p = default_row()
    p[L.KK_SPECULAR_OFFSET] = offset
    theta_r = np.linspace(-math.pi / 2, math.pi / 2, 18001)  # step 0.01°
    spec = np.array([scalar(theta_i, t, p)[1, 0] for t in theta_r])
    mirror = 2.0 * float(p[L.KK_SPECULAR_OFFSET]) - theta_i  # cone θ = −θi, shifted by 2α
    assert theta_r[np.argmax(spec)] == pytest.approx(mirror, abs=D(0.01))
    assert scalar(theta_i, mirror, p)[1] == pytest.approx(np.full(3, 0.5), rel=1e-6)  # Ks · 1


@pytest.mark.parametrize("beta_deg", [2.0, 5.0, 10.0])
def test_roughness_is_the_longitudinal_width(beta_deg):
    p = default_row()
    p[L.KK_SPECULAR_ROUGHNESS] = D(beta_deg)
    alpha = float(p[L.KK_SPECULAR_OFFSET])
    beta = float(p[L.KK_SPECULAR_ROUGHNESS])
    # One width away from the peak in θh: ≈ exp(−1/2) (second-order match of cos^p).
    assert kajiya.specular_shape(alpha + beta, alpha + beta, p) == pytest.approx(math.exp(-0.5), rel=0.02)
    assert kajiya.specular_shape(alpha - beta, alpha - beta, p) == pytest.approx(math.exp(-0.5), rel=0.02)


def test_large_offset_makes_no_second_highlight():
    p = default_row()
    p[L.KK_SPECULAR_OFFSET] = D(60)
    p[L.KK_SPECULAR_ROUGHNESS] = D(40)
    alpha, beta = float(p[L.KK_SPECULAR_OFFSET]), float(p[L.KK_SPECULAR_ROUGHNESS])
    thetas = np.linspace(-math.pi / 2, math.pi / 2, 181)
    for ti in thetas:
        for tr in thetas:
            x = 0.5 * (ti + tr) - alpha
            value = scalar(ti, tr, p)[1, 0]
            if abs(x) >= math.pi / 4:  # cos(2x) ≤ 0 here, and again > 0 beyond 3π/4
                assert value == 0.0
            else:
                assert value == pytest.approx(0.5 * math.cos(2 * x) ** (1 / (4 * beta**2)), rel=1e-6)
    assert scalar(-math.pi / 2, -math.pi / 2, p)[1, 0] == 0.0  # 2x = −300°: cos > 0, still cut


def test_finite_and_non_negative_at_grazing_and_degenerate():
    p_rows = [default_row() for _ in range(3)]
    p_rows[1][L.KK_SPECULAR_ROUGHNESS] = 0.0
    p_rows[2][L.KK_SPECULAR_SCALE] = 1e6
    p_rows[2][L.KK_DIFFUSE_COLOR : L.KK_DIFFUSE_COLOR + 3] = 40.0
    kk = np.stack(p_rows)
    u = np.array([0.0, 0.0, 1.0], np.float32)
    dirs = np.array([[0, 0, 1], [0, 0, -1], [1, 0, 0], [0.6, 0, 0.8], [0, 1, 0], [0, 0, 0]], np.float32)
    wi, wr = (a.reshape(-1, 3) for a in np.meshgrid(np.arange(6), np.arange(6), indexing="ij"))
    wi, wr = dirs[wi.ravel()], dirs[wr.ravel()]
    k = len(wi)
    for tangent in (np.tile(u, (k, 1)), np.zeros((k, 3), np.float32)):
        for row in range(3):
            out = kajiya.shade(wi, wr, tangent, np.full(k, row, np.int32), kk, 0)
            assert np.all(np.isfinite(out)) and np.all(out >= 0.0)
    # θi = θr = 90°: θh = 90° is more than 45° from the −5° offset, so no highlight.
    assert np.all(scalar(math.pi / 2, math.pi / 2, kk[1])[1] == 0.0)
    # Scale 0 removes only that component.
    off = default_row()
    off[L.KK_SPECULAR_SCALE] = 0.0
    assert np.all(scalar(0.1, -0.3, off)[1] == 0.0)
    np.testing.assert_array_equal(scalar(0.1, -0.3, off)[0], scalar(0.1, -0.3, default_row())[0])


def test_shade_equals_scalar():
    rng = np.random.default_rng(9)
    k = 150
    wi, wr, tangent = (unit(rng.normal(size=(k, 3))).astype(np.float32) for _ in range(3))
    tangent[:4] = 0.0
    kk = np.stack([default_row(), default_row()])
    kk[1, L.KK_SPECULAR_OFFSET] = D(12)
    curve = rng.integers(0, 2, k).astype(np.int32)
    out = kajiya.shade(wi, wr, tangent, curve, kk, 123)
    assert out.shape == (k, 2, 3) and out.dtype == np.float32
    expected = np.array(
        [scalar(*fiber_angles(a, b, c)[:2], kk[i]) for a, b, c, i in zip(wi, wr, tangent, curve)]
    )
    np.testing.assert_allclose(out, expected, rtol=1e-6, atol=1e-30)
    with pytest.raises(IndexError):
        kajiya.shade(wi, wr, tangent, curve + 5, kk, 0)
