"""The physical baseline against Mitsuba 3's ``hair`` BSDF (an independent implementation).

Mitsuba is a test extra, not a runtime dependency. Its ``hair`` plugin (src/bsdfs/hair.cpp)
works in a local shading frame where **y is the fiber tangent** (sin θ = w.y), z the
surface normal at the hit point and x completes the frame; the azimuth is atan2(w.z, w.x)
and h is not a parameter: it is recovered from ``si.wi`` as h = sin γ, γ the signed
angle between the normal and si.wi projected into the normal plane. Mitsuba's ``si.wi``
points to the viewer (our ``wo``) and its ``wo`` to the light (our ``wi``); ``eval``
returns the cosine-weighted value, which for this plugin is S = Σ_p M_p A_p N_p, i.e.
our ``f · cos θi``.

So for a point at offset h, the surface normal is n = h·y + √(1−h²)·z of our fiber frame
(docs/physical.md), and Mitsuba's frame is (s, t, n) = (t × n, tangent, n).

Tolerances: Mitsuba runs in float32 and approximates log I0 (a truncated series and
half of the first asymptotic term for arguments > 12, used for v < 0.1), which puts its
M_p up to 0.6% low for smooth fibers (docs/physical.md). Hence 1% relative (plus 1e-5
absolute for values near 0) in general, and 0.2% where every v_p > 0.1 and I0's
argument stays ≤ 10 (Mitsuba's 11-term series is then within 0.07%).
"""

import math

import numpy as np
import pytest

mi = pytest.importorskip("mitsuba")
try:
    mi.set_variant("scalar_rgb")
except (AttributeError, ImportError, ValueError) as exc:  # variant not built
    pytest.skip(f"mitsuba scalar_rgb variant unavailable: {exc}", allow_module_level=True)

from usdhair.shading import physical as P  # noqa: E402

PARAMETER_SETS = {
    # name: (ours: ior, beta_m, beta_n, alpha_deg, sigma_a | None; mitsuba extras)
    "brown_melanin": (1.55, 0.3, 0.3, 2.0, None, {"eumelanin": 1.3, "pheomelanin": 0.2}),
    "smooth_blonde": (1.55, 0.12, 0.15, 3.0, (0.2, 0.5, 1.1), None),
    "rough_lossless": (1.6, 0.7, 0.8, -2.0, (0.0, 0.0, 0.0), None),
    "water_tilted": (1.33, 0.45, 0.2, 6.0, (1.5, 2.0, 3.0), None),
    "black": (1.55, 0.25, 0.6, 2.5, None, {"eumelanin": 8.0, "pheomelanin": 0.0}),
}
TIGHT = {"rough_lossless"}  # every v_p > 0.1 and cos·cos/v ≤ 10 there


def unit(a):
    a = np.asarray(a, np.float64)
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


def make(name):
    ior, beta_m, beta_n, alpha_deg, sigma_a, melanin = PARAMETER_SETS[name]
    spec = {
        "type": "hair",
        "int_ior": ior,
        "ext_ior": 1.0,
        "longitudinal_roughness": beta_m,
        "azimuthal_roughness": beta_n,
        "scale_tilt": alpha_deg,
    }
    if melanin is not None:
        spec.update(melanin)
        sigma_a = P.sigma_a_from_melanin(melanin["eumelanin"], melanin["pheomelanin"])
    else:
        spec["sigma_a"] = {"type": "rgb", "value": [float(x) for x in sigma_a]}
    ours = P.derive(P.physical_rows(ior, beta_m, beta_n, math.radians(alpha_deg), sigma_a))
    return ours, mi.load_dict(spec)


def mitsuba_frames(wo, tangent, h, side=1.0):
    """(s, t, n) per point: Mitsuba's local frame for our (wo, tangent, h) convention.

    ``side = −1`` puts the hit on the other side of the fiber (the wrong convention)."""
    x = unit(tangent)
    z = unit(wo - np.einsum("kj,kj->k", wo, x)[:, None] * x)
    y = np.cross(z, x)
    n = side * h[:, None] * y + np.sqrt(1 - h * h)[:, None] * z
    return np.cross(x, n), x, n


def to_local(v, s, t, n):
    return mi.Vector3f(float(v @ s), float(v @ t), float(v @ n))


def random_pairs(n, seed):
    rng = np.random.default_rng(seed)
    wo = unit(rng.normal(size=(n, 3)))
    wi = unit(rng.normal(size=(n, 3)))
    tangent = unit(rng.normal(size=(n, 3)))
    h = rng.uniform(-0.999, 0.999, n)
    return wo, wi, tangent, h


def ours_s_and_pdf(d, wi, wo, tangent, h):
    k = wi.shape[0]
    cur = np.zeros(k, np.int32)
    cos_i = np.sqrt(np.maximum(0, 1 - np.einsum("kj,kj->k", wi, unit(tangent)) ** 2))
    s = P.shade(wi, wo, tangent, h, cur, d).astype(np.float64).sum(axis=1) * cos_i[:, None]
    return s, P.pdf_batch(wi, wo, tangent, h, cur, d)


def mitsuba_s_and_pdf(bsdf, wi, wo, tangent, h, side=1.0):
    ctx = mi.BSDFContext()
    fs, ft, fn = mitsuba_frames(wo, tangent, h, side)
    s_m = np.empty((wi.shape[0], 3))
    pdf_m = np.empty(wi.shape[0])
    for k in range(wi.shape[0]):
        si = mi.SurfaceInteraction3f()
        si.wi = to_local(wo[k], fs[k], ft[k], fn[k])
        w = to_local(wi[k], fs[k], ft[k], fn[k])
        s_m[k] = np.array(bsdf.eval(ctx, si, w))
        pdf_m[k] = bsdf.pdf(ctx, si, w)
    return s_m, pdf_m


def mitsuba_m_ratio(d, wi, wo, tangent):
    """(K, 4): Mitsuba's M_p over ours at the same (tilted) angles, p = 0..3."""
    x = unit(tangent)
    sin_o = np.einsum("kj,kj->k", wo, x)
    sin_i = np.einsum("kj,kj->k", wi, x)
    ratio = np.ones((wi.shape[0], 4))
    up = mi.Vector3f(0.0, 1.0, 0.0)
    for k in range(wi.shape[0]):
        cos_o = math.sqrt(max(0.0, 1 - sin_o[k] ** 2))
        cos_i = math.sqrt(max(0.0, 1 - sin_i[k] ** 2))
        for p in range(4):
            so, co = P.tilted(sin_o[k], cos_o, p, d[0])
            ours = P.longitudinal_m(
                sin_i[k], cos_i, so, co, d[0, P.DERIVED_INV_V + p], d[0, P.DERIVED_MP_LOG_NORM + p]
            )
            theirs = (
                2
                * math.pi
                * mi.warp.square_to_rough_fiber_pdf(
                    mi.Vector3f(co, so, 0.0),
                    mi.Vector3f(cos_i, sin_i[k], 0.0),
                    up,
                    1.0 / d[0, P.DERIVED_V + p],
                )
            )
            if ours > 1e-30:
                ratio[k, p] = theirs / ours
    return ratio


def relative_error(a, b, floor=1e-5):
    return np.abs(a - b) / (np.maximum(np.abs(a), np.abs(b)) + floor)


@pytest.mark.parametrize("name", sorted(PARAMETER_SETS))
def test_eval_and_pdf_match_mitsuba(name):
    d, bsdf = make(name)
    wo, wi, tangent, h = random_pairs(1000, seed=sorted(PARAMETER_SETS).index(name))
    s, density = ours_s_and_pdf(d, wi, wo, tangent, h)
    s_m, pdf_m = mitsuba_s_and_pdf(bsdf, wi, wo, tangent, h)
    rtol = 2e-3 if name in TIGHT else 1e-2
    err = relative_error(s, s_m)
    assert err.max() < rtol, (name, err.max())
    assert relative_error(density, pdf_m).max() < rtol


@pytest.mark.parametrize("name", ["smooth_blonde", "black"])
def test_the_remaining_difference_is_mitsubas_longitudinal_approximation(name):
    # Give our lobes Mitsuba's M_p (its warp.square_to_rough_fiber_pdf at the same tilted
    # angles) and the two agree to float32 precision: nothing else differs.
    d, bsdf = make(name)
    wo, wi, tangent, h = random_pairs(300, seed=41)
    k = wi.shape[0]
    lobes = P.shade(wi, wo, tangent, h, np.zeros(k, np.int32), d).astype(np.float64)
    cos_i = np.sqrt(np.maximum(0, 1 - np.einsum("kj,kj->k", wi, unit(tangent)) ** 2))
    ratio = mitsuba_m_ratio(d, wi, wo, tangent)
    s_as_mitsuba = np.einsum("kpc,kp->kc", lobes, ratio) * cos_i[:, None]
    s_m, _ = mitsuba_s_and_pdf(bsdf, wi, wo, tangent, h)
    s = lobes.sum(axis=1) * cos_i[:, None]
    assert relative_error(s, s_m).max() > 1e-3  # the approximation is visible here
    assert relative_error(s_as_mitsuba, s_m).max() < 2e-4


def test_the_h_convention_is_what_makes_them_agree():
    # Same pairs, the hit put on the other side of the fiber: most values disagree.
    d, bsdf = make("smooth_blonde")
    wo, wi, tangent, h = random_pairs(400, seed=21)
    s, _ = ours_s_and_pdf(d, wi, wo, tangent, h)
    s_right, _ = mitsuba_s_and_pdf(bsdf, wi, wo, tangent, h)
    s_wrong, _ = mitsuba_s_and_pdf(bsdf, wi, wo, tangent, h, side=-1.0)
    assert np.abs(s - s_right).sum() < 5e-3 * s.sum()
    assert np.abs(s - s_wrong).sum() > 0.2 * s.sum()


@pytest.mark.parametrize("name", ["brown_melanin", "water_tilted"])
def test_mitsuba_samples_are_ours(name):
    # Mitsuba's sample(): the lobe from sample1 (then rescaled to pick the azimuth), M_p
    # from sample2. Fed the same numbers, our sampler returns the same direction, and
    # our pdf and weight at Mitsuba's direction are Mitsuba's.
    d, bsdf = make(name)
    rng = np.random.default_rng(31)
    n = 300
    wo, _, tangent, h = random_pairs(n, seed=32)
    fs, ft, fn = mitsuba_frames(wo, tangent, h)
    ctx = mi.BSDFContext()
    checked = 0
    for k in range(n):
        u0, u2, u3 = rng.random(3)
        si = mi.SurfaceInteraction3f()
        si.wi = to_local(wo[k], fs[k], ft[k], fn[k])
        bs, weight = bsdf.sample(ctx, si, float(u0), mi.Point2f(float(u2), float(u3)))
        if not bs.pdf > 0:
            continue
        local = np.array(bs.wo, dtype=np.float64)
        wi_m = local[0] * fs[k] + local[1] * ft[k] + local[2] * fn[k]

        x = unit(tangent[k])
        sin_o = float(wo[k] @ x)
        cos_o = math.sqrt(max(0.0, 1 - sin_o * sin_o))
        _, chord = P.refraction(sin_o, cos_o, h[k], d[0, P.DERIVED_ETA])
        q = np.array(P.lobe_probabilities(cos_o, h[k], chord, d[0]))
        edges = np.concatenate([[0.0], np.cumsum(q)])
        if np.min(np.abs(edges - u0)) < 1e-4:  # float32 could pick the neighbouring lobe
            continue
        p = int(np.searchsorted(edges, u0, side="right") - 1)
        # Mitsuba's azimuth turns from s to n, about −tangent: the opposite way round from
        # ours (y to z about +tangent), so its logistic number u is our 1 − u.
        u1 = 1.0 - (u0 - edges[p]) / q[p]
        wi, density, f = P.sample(wo[k], tangent[k], h[k], d[0], u0, u1, u2, u3)
        assert wi @ wi_m > 1 - 2e-5, (k, wi, wi_m)
        own_pdf = P.pdf(wi_m, wo[k], tangent[k], h[k], d[0])
        assert own_pdf == pytest.approx(bs.pdf, rel=1e-2, abs=1e-5)
        out = np.empty((4, 3))
        P.eval_lobes(wi_m, wo[k], tangent[k], h[k], d[0], out)
        cos_i = math.sqrt(max(0.0, 1 - float(wi_m @ x) ** 2))
        assert out.sum(axis=0) * cos_i / own_pdf == pytest.approx(np.array(weight), rel=1e-2, abs=1e-5)
        checked += 1
    assert checked > 0.9 * n
