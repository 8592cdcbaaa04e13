"""The physical model's multiple scattering on a groom against Mitsuba 3 (CI-sized).

A small version of bench/bench_physical_mitsuba.py (docs/physical.md, "Multiple scattering
against Mitsuba 3"): the same 1000-strand groom, no head, brown melanin look, one side light
(level, from screen right: Mitsuba's multiple scattering is ≈ 24 % of its beauty there), 48²
px. Mitsuba's ``path`` integrator (``scalar_rgb``, the ``hair`` BSDF on ``bsplinecurve``) is
the reference; its multiple scattering is its path render minus its ``max_depth`` 2 render.

Tolerances, from the noise measured at this size (three seeds each): the path tracer's
beauty over Mitsuba's scatters by ≈ 3 % per seed (0.97–1.03) and its multiple scattering
by ≈ 7 % (0.94–1.07), so 10 % and 25 % (≈ 3.5 σ). The default integrator's photon
multiple scattering reads 0.73–1.02 of Mitsuba's per seed here (its map's noise at 48²:
27 648 photons), so the mean of two seeds is asked to be within 0.7–1.3 and the beauty within
8 %; before the photon walk's weight was fixed (docs/physical.md) it read 0.38–0.86 per seed.
≈ 40 s warm.
"""

import pathlib
import sys

import numpy as np
import pytest

mi = pytest.importorskip("mitsuba")
try:
    mi.set_variant("scalar_rgb")
except (AttributeError, ImportError, ValueError) as exc:  # variant not built
    pytest.skip(f"mitsuba scalar_rgb variant unavailable: {exc}", allow_module_level=True)

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "bench"))
import bench_physical_mitsuba as B  # noqa: E402

LIGHT = "side-level"
RESOLUTION = 48
STRANDS = 1000


@pytest.fixture(scope="module")
def renders(tmp_path_factory):
    points, widths = B.make_strands(STRANDS)
    curve_file = tmp_path_factory.mktemp("mitsuba") / "hair.txt"
    B.write_curves(points, widths, curve_file)
    stage = B.usd_stage(points, widths, B.LIGHTS[LIGHT])
    camera = B.camera_of(stage)
    full = B.mitsuba_scene(mi, curve_file, camera, B.LIGHTS[LIGHT], RESOLUTION, B.PATH_BOUNCES + 1)
    single = B.mitsuba_scene(mi, curve_file, camera, B.LIGHTS[LIGHT], RESOLUTION, 2)
    mitsuba = np.mean([B.mitsuba_render(mi, full, 256, 100 + s)[0].sum() for s in (0, 1)])
    mitsuba_d2 = np.mean([B.mitsuba_render(mi, single, 64, 100 + s)[0].sum() for s in (0, 1)])
    ours = B.Ours(stage, RESOLUTION)
    try:
        path, _ = ours.path(32, 0)
        default = [ours.default(16, s)[0] for s in (0, 1)]
    finally:
        ours.close()
    return {
        "mitsuba": float(mitsuba),
        "mitsuba_ms": float(mitsuba - mitsuba_d2),
        "path": float(B.beauty(path).sum()),
        "path_ms": float((B.beauty(path) - B.direct(path)).sum()),
        "default": float(np.mean([B.beauty(r).sum() for r in default])),
        "default_ms": float(np.mean([(B.beauty(r) - B.direct(r)).sum() for r in default])),
    }


def test_setups_match_and_mitsuba_has_multiple_scattering(renders):
    share = renders["mitsuba_ms"] / renders["mitsuba"]
    assert 0.15 < share < 0.35, share  # measured 0.24 (bench, 96² px)


def test_path_tracer_matches_mitsuba(renders):
    assert renders["path"] / renders["mitsuba"] == pytest.approx(1.0, abs=0.10)
    assert renders["path_ms"] / renders["mitsuba_ms"] == pytest.approx(1.0, abs=0.25)


def test_default_integrator_has_bounded_multiple_scattering(renders):
    ratio = renders["default_ms"] / renders["mitsuba_ms"]
    assert 0.7 < ratio < 1.3, ratio
    assert renders["default"] / renders["mitsuba"] == pytest.approx(1.0, abs=0.08)
