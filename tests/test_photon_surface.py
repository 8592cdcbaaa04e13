"""The light hair scatters onto meshes under ``--ms photons`` (``surface_photons``): the
density estimate's units, and the backdrop behind a hair sheet against the path tracer
(docs/multiple_scattering.md, "The head")."""

import numpy as np
from conftest import build_sheet_stage


def _plane(rng, n, z=0.3):
    return np.column_stack([rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), np.full(n, z)])


def test_surface_density_estimate_reads_a_uniform_irradiance():
    """Records spread uniformly over a plane at irradiance E read E (the kernel integrates
    to one over its disk), and nothing from the other side."""
    from usdhair.integrators import surface_photons as sp

    rng = np.random.default_rng(3)
    n, irradiance, area = 100_000, 2.5, 4.0
    up = np.array([0.0, 0.0, 1.0])
    radius = sp.choose_radius(n, area, voxel=0.05)
    surface = sp.build(_plane(rng, n), np.tile(up, (n, 1)), np.full((n, 3), irradiance * area / n), radius)
    q = _plane(rng, 4000)
    q[:, :2] *= 0.8  # a radius or more from the plane's edge
    front = sp.irradiance(surface, q, np.tile(up, (len(q), 1)))
    back = sp.irradiance(surface, q, np.tile(-up, (len(q), 1)))
    assert abs(front.mean() / irradiance - 1.0) < 0.02  # measured 1.003
    assert back.max() == 0.0


def test_backdrop_behind_hair_matches_the_path_tracer():
    """A backdrop behind a lit hair sheet: its diffuse light under --ms photons (visibility-
    only direct light plus the surface map) against the path tracer. Measured at these
    settings (24², 40 hairs): photons/path 0.96-1.03 over four seeds (against three path
    seeds' mean), the path's own spread ±1.7 %; at 32² without the map it reads 0.75, with
    the map added to the Tf-attenuated direct light (light through hair counted twice)
    1.27-1.28."""
    from usdhair.integrators import path as pathtrace
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.session import RenderSession

    def diffuse(integrator=None, spp=4):
        stage = build_sheet_stage(n_curves=40, spacing=0.03, resolution=(24, 24), bend=0.6, head=True)
        options = RenderOptions(spp=spp, resolution=(24, 24), validate=False, ms="photons", shadows="exact")
        with RenderSession(stage, options) as session:
            images = session.render(integrator, spp=spp)
        return float(images["diffuse"][..., :3].astype(np.float64).sum())

    reference = diffuse(pathtrace.PathIntegrator(pathtrace.PathOptions(max_bounces=16)), spp=24)
    ratio = diffuse() / reference
    assert 0.9 < ratio < 1.1, ratio
