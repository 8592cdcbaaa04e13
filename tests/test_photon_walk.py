"""The photon walk's batch kernels: the same photons on the calling thread as in parallel.

Small batches (the tail bounces' few photons) run serial twins of the parallel kernels
(a parallel launch costs more than they do); the map must not depend on which ran."""

import numpy as np
import pytest
from conftest import build_small_groom


@pytest.fixture(scope="module")
def prepared():
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.session import RenderSession

    options = RenderOptions(spp=1, resolution=(32, 32), validate=False, ms="photons", shadows="exact")
    session = RenderSession(build_small_groom(), options)
    session.render()
    yield session.prepared
    session.close()


def _build(prepared, monkeypatch, serial_below):
    """The photon map and surface records, every batch of at most ``serial_below`` rows
    on the calling thread."""
    from usdhair.embree import trace
    from usdhair.integrators import path, photon_map, photons, sampling
    from usdhair.shading import artist

    for module, name in (
        (path, "SERIAL_ROWS"),
        (photons, "SERIAL_ROWS"),
        (photon_map, "SERIAL_ROWS"),
        (sampling, "SERIAL_UNIFORMS"),
        (trace, "CHUNK_RAYS"),  # the dispatch only: the kernels keep their compiled chunk
        (artist, "SAMPLE_CHUNK"),
    ):
        monkeypatch.setattr(module, name, serial_below)
    surface = []
    maps = photon_map.build(prepared, [0], 20_000, 3, surface=surface)
    monkeypatch.undo()
    return maps, surface


def test_photon_map_is_the_same_on_one_thread_and_in_parallel(prepared, monkeypatch):
    parallel = _build(prepared, monkeypatch, 0)
    serial = _build(prepared, monkeypatch, 1 << 40)
    assert parallel[0] and parallel[0][0].records > 1000
    for a, b in zip(parallel[0], serial[0]):
        for field in ("start", "direction", "flux", "backward", "direct", "inv_area"):
            assert np.array_equal(getattr(a, field), getattr(b, field)), field
    assert len(parallel[1]) == len(serial[1]) > 0
    for a, b in zip(parallel[1], serial[1]):
        for x, y in zip(a, b):
            assert np.array_equal(x, y)


def test_refined_cells_follow_the_records_a_knot_would_read():
    """The knots' records estimated from the voxels' counts weighted by their hair area:
    below REFINE_ABOVE x KNOT_RECORDS the grid stays; above, the cells grow as the cube
    root of the excess, capped at MAX_REFINE."""
    from usdhair.integrators import photon_map as P

    area = np.array([1.0, 1.0, 0.0, 2.0])

    def chunks(per_voxel):  # one event's records: voxel v holds per_voxel[v], first events none
        voxel = np.repeat(np.arange(len(per_voxel), dtype=np.int32), per_voxel)
        return [(voxel, None, None, None, np.zeros(len(voxel), np.bool_))]

    # 8 knots' voxels of 10 records: 80 per knot, below the threshold.
    assert P.refined_cells(48, chunks([10, 10, 500, 10]), area) == 48  # the empty-hair voxel does not count
    # 320 per knot: 2.5x the target, above REFINE_ABOVE (2): cells x 2.5^(1/3)
    assert P.refined_cells(48, chunks([40] * 4), area) == round(48 * 2.5 ** (1 / 3))
    per_voxel = P.KNOT_RECORDS  # a knot reads 8 voxels: 8x the target (above REFINE_ABOVE)
    assert P.refined_cells(48, chunks([per_voxel] * 4), area) == 96  # 2x the cells: 1/8 the records
    assert P.refined_cells(48, chunks([1000 * per_voxel] * 4), area) == int(48 * P.MAX_REFINE)
    assert P.refined_cells(48, chunks([5] * 4), np.zeros(4)) == 48  # no hair: nothing to refine


def test_a_dense_map_is_binned_finer_with_the_same_records(prepared, monkeypatch):
    """``refine``: the same records (the walk does not change) on a finer grid, its hair
    area binned again; the surface map keeps the base grid's cell size."""
    from usdhair.integrators import photon_map

    coarse = photon_map.build(prepared, [0], 20_000, 3)[0]
    monkeypatch.setattr(photon_map, "KNOT_RECORDS", 1)  # every map counts as dense
    monkeypatch.setattr(photon_map, "REFINE_ABOVE", 1.0)
    fine = photon_map.build(prepared, [0], 20_000, 3, refine=True)[0]
    assert np.all(fine.dims > coarse.dims) and fine.records == coarse.records > 1000
    cell = 1.0 / np.linalg.norm(coarse.grid[0])
    assert fine.base_cell == pytest.approx(cell) and 1.0 / np.linalg.norm(fine.grid[0]) < 0.5 * cell
    for name in ("flux", "direction"):  # the same records, filed in other voxels
        assert np.allclose(np.sort(getattr(fine, name), axis=0), np.sort(getattr(coarse, name), axis=0))
    assert np.isclose(
        (1.0 / fine.inv_area[fine.inv_area > 0]).sum(), (1.0 / coarse.inv_area[coarse.inv_area > 0]).sum()
    )
    assert photon_map.build(prepared, [0], 20_000, 3, refine=False)[0].dims.tolist() == coarse.dims.tolist()
