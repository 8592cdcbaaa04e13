"""A distant light's emission footprint (usdhair/integrators/photon_footprint.py).

The footprint must hold every photon of the disk that hits something (else light is
lost), and photons drawn over it at the disk's density must carry the disk's flux into
the scene (else the estimate moves)."""

import math

import numpy as np
import pytest
from conftest import build_sheet_stage, build_small_groom


def _prepared(stage, resolution=(32, 32)):
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.session import RenderSession

    options = RenderOptions(spp=1, resolution=resolution, validate=False, ms="photons", shadows="exact")
    session = RenderSession(stage, options)
    session.render()
    return session


def _disk_hits(prepared, light, count, seed, scene):
    """(the footprint cell each photon that hits left from, the flux of those photons per
    unit radiance (3,), the photons emitted) of one emission."""
    from usdhair.embree import trace
    from usdhair.integrators import photon_footprint as fp
    from usdhair.integrators import photons
    from usdhair.integrators.sampling import pass_key

    centre, radius = photons.emitter_sphere(prepared)
    table = prepared.lights
    origins, directions, flux = photons.emit(
        table, light, pass_key(seed, 0, 1000), count, centre, radius, unit=True, scene=scene
    )
    hits = trace.trace_primary(prepared.embree, origins, directions, 0.0, np.inf)
    hit = hits.kind != trace.KIND_MISS
    _, _, b, c = fp.disk_basis(*(float(x) for x in table.frames[light, 3]))
    rel = origins[hit].astype(np.float64) - centre
    xy = np.stack([rel @ np.array(b), rel @ np.array(c)], axis=1)
    cell = 2.0 * radius / fp.FOOTPRINT_CELLS
    ij = np.floor((xy + radius) / cell).astype(np.int64)
    return ij[:, 1] * fp.FOOTPRINT_CELLS + ij[:, 0], flux[hit].sum(axis=0), len(origins)


STAGES = {
    "groom with head": build_small_groom,
    "catmull-rom sheet": lambda: build_sheet_stage(basis="catmullRom", bend=0.8),
    "linear sheet": lambda: build_sheet_stage(basis="linear", light_dir=(0.9, 0.1, 0.4)),
    "bezier sheet": lambda: build_sheet_stage(basis="bezier", n_pts=7, light_dir=(-0.2, 1.0, 0.3)),
}


@pytest.fixture(scope="module", params=list(STAGES))
def session(request):
    session = _prepared(STAGES[request.param]())
    yield session
    session.close()


def _distant(prepared):
    from usdhair.rendering import lights as lights_mod

    found = [
        i for i in range(len(prepared.lights.kinds)) if int(prepared.lights.kinds[i]) == lights_mod.DISTANT
    ]
    assert found
    return found[0]


def test_every_photon_of_the_disk_that_hits_lies_in_the_footprint(session):
    from usdhair.integrators import photon_footprint as fp
    from usdhair.integrators import photons

    prepared = session.prepared
    light = _distant(prepared)
    centre, radius = photons.emitter_sphere(prepared)
    table = prepared.lights
    found = fp.footprint(prepared.scene, table.frames[light, 3], table.sizes[light, 0], centre, radius)
    assert found is not None, "the footprint saves nothing on this scene"
    cells, cell = found
    assert len(cells) * cell * cell < 0.95 * math.pi * radius * radius
    hit_cells, _, _ = _disk_hits(prepared, light, 200_000, 1, scene=None)
    assert len(hit_cells) > 1000
    assert np.isin(hit_cells, cells).all()


def test_the_footprint_brings_the_disks_flux_with_fewer_photons(session):
    prepared = session.prepared
    light = _distant(prepared)
    count = 200_000
    disk = [_disk_hits(prepared, light, count, seed, scene=None) for seed in (1, 2)]
    foot = [_disk_hits(prepared, light, count, seed, scene=prepared.scene) for seed in (1, 2)]
    assert all(f[2] < 0.95 * count for f in foot)
    # The same density: as many photons hit, with the same flux each (binomial noise ~0.5 %).
    hits_disk = np.mean([len(d[0]) for d in disk])
    hits_foot = np.mean([len(f[0]) for f in foot])
    assert abs(hits_foot / hits_disk - 1.0) < 0.03
    flux_disk = np.mean([d[1] for d in disk], axis=0)
    flux_foot = np.mean([f[1] for f in foot], axis=0)
    np.testing.assert_allclose(flux_foot, flux_disk, rtol=0.03)


def test_a_wide_cone_or_a_scene_filling_the_disk_keeps_the_disk():
    from usdhair.integrators import photon_footprint as fp

    class Scene:
        curves = ()
        meshes = ()

    assert fp.footprint(Scene(), (0.0, 0.0, 1.0), math.cos(math.radians(70)), np.zeros(3), 1.0) is None
    assert fp.footprint(Scene(), (0.0, 0.0, 0.0), 1.0, np.zeros(3), 1.0) is None

    class Mesh:
        # two triangles covering the square about the disk
        vertices = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]], np.float32)
        indices = np.array([[0, 1, 2], [0, 2, 3]], np.int32)

    Scene.meshes = (Mesh(),)
    assert fp.footprint(Scene(), (0.0, 0.0, 1.0), 1.0, np.zeros(3), 1.0) is None
