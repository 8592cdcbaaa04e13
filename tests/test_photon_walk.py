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
