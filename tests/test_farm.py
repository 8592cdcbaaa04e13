"""Tiles and Dask farms (issue 11): a tiled render equals the untiled one bit for bit, on a
LocalCluster of worker processes too, with a worker killed mid-job, and a resubmitted
job renders only what is missing. Tiny images and few curves: the file runs in well
under a minute."""

import json
import os
import re
import signal

import numpy as np
import pytest
from conftest import build_sheet_stage
from test_pipeline import animated_points_stage, run

from usdhair.pipeline import farm, tiles
from usdhair.rendering import output
from usdhair.rendering.options import RenderOptions
from usdhair.rendering.session import RenderSession

distributed = pytest.importorskip("distributed")

SIZE = (24, 20)
FRAMES = [1.0, 2.0, 3.0]
OPTIONS = {
    "spp": 2,
    "seed": 7,
    "resolution": SIZE,
    "camera": None,
    "aovs": None,
    "curve_shape": "round",
    "skip_invalid": False,
    "shadows": "ribbons",
}


def same_images(a, b):
    return list(a) == list(b) and all(np.array_equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("shadows", ["ribbons", "exact", "vertex", "voxel"])
def test_a_tiled_render_equals_the_untiled_one_bit_for_bit(shadows):
    stage = build_sheet_stage(resolution=(23, 17), head=True, bend=0.6)
    with RenderSession(stage, RenderOptions(spp=3, seed=11, shadows=shadows)) as session:
        whole = session.render()
        windows = tiles.split(23, 17, 5)
        merged = tiles.merge(23, 17, [(w, tiles.render_tile(session, w)) for w in windows])
    assert len(windows) > 1
    assert same_images(whole, merged)


def test_tiles_cover_the_image_once():
    for width, height, count in ((7, 5, 4), (1, 9, 3), (64, 64, 16), (3, 3, 50)):
        windows = tiles.split(width, height, count)
        cover = np.zeros((height, width), int)
        for x0, y0, x1, y1 in windows:
            cover[y0:y1, x0:x1] += 1
        assert np.all(cover == 1)
    with pytest.raises(ValueError):
        tiles.merge(4, 4, [((0, 0, 2, 4), {"beauty": np.zeros((4, 2, 4), np.float32)})])


def cut(image, windows):
    """The tiles of ``image`` ({layer: (H, W, C)}) at ``windows``, as ``merge`` takes them."""
    return [(w, {name: a[w[1] : w[3], w[0] : w[2]].copy() for name, a in image.items()}) for w in windows]


def test_merge_puts_every_tile_at_its_window_with_its_layout():
    """Every pixel distinct, layers of 4, 1 and 3 channels in float32, half and int32: any
    tile pasted at another place, or a channel or type changed, breaks the equality."""
    height, width = 19, 29
    index = np.arange(height * width).reshape(height, width, 1)
    image = {
        "beauty": np.concatenate([index + 0.25 * c for c in range(4)], axis=2).astype(np.float32),
        "depth": (index * 1e-3).astype(np.float16),
        "id": np.concatenate([index, -index, 7 * index], axis=2).astype(np.int32),
    }
    for count in (1, 4, 7, 30, 200):
        windows = tiles.split(width, height, count)
        merged = tiles.merge(width, height, cut(image, windows))
        assert same_images(image, merged), count
        assert all(merged[k].dtype == image[k].dtype for k in image)
    pieces = cut(image, tiles.split(width, height, 30))
    size = [(w[2] - w[0], w[3] - w[1]) for w, _ in pieces]
    i, j = next((i, j) for i in range(len(pieces)) for j in range(i + 1, len(pieces)) if size[i] == size[j])
    swapped = list(pieces)
    swapped[i], swapped[j] = (pieces[i][0], pieces[j][1]), (pieces[j][0], pieces[i][1])
    assert not same_images(image, tiles.merge(width, height, swapped))  # the same tiles, misplaced


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda p: p[:-1], "exactly once"),
        (lambda p: [*p, p[0]], "exactly once"),
        (lambda p: [((0, 0, 40, 5), p[0][1]), *p[1:]], "outside the 29x19 image"),
        (lambda p: [*p[:-1], (p[-1][0], {"beauty": p[-1][1]["beauty"]})], "has layers ['beauty']"),
        (
            lambda p: [*p[:-1], (p[-1][0], {**p[-1][1], "beauty": p[-1][1]["beauty"][..., :3]})],
            "layer 'beauty' is",
        ),
        (
            lambda p: [*p[:-1], (p[-1][0], {**p[-1][1], "depth": p[-1][1]["depth"].astype(np.float64)})],
            "float64, expected",
        ),
        (lambda p: [], "no tiles"),
    ],
    ids=["gap", "overlap", "outside", "layers", "channels", "dtype", "none"],
)
def test_merge_refuses_tiles_that_do_not_make_the_image(change, message):
    image = {"beauty": np.ones((19, 29, 4), np.float32), "depth": np.zeros((19, 29, 1), np.float32)}
    pieces = cut(image, tiles.split(29, 19, 6))
    with pytest.raises(ValueError, match=re.escape(message)):
        tiles.merge(29, 19, change(pieces))


@pytest.fixture(scope="module")
def stage_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("farm") / "pts.usda"
    animated_points_stage(path)
    return path


@pytest.fixture(scope="module")
def reference(stage_file):
    """Each frame rendered whole in this process."""
    from usdhair.usd.scene import open_stage

    out = {}
    with RenderSession(open_stage(stage_file), RenderOptions(**OPTIONS)) as session:
        for frame in FRAMES:
            session.options.time = frame
            out[frame] = dict(session.render())
    return out


@pytest.fixture(scope="module")
def client():
    c = farm.connect(workers=2)
    yield c
    cluster = c.cluster
    c.close()
    cluster.close()


def test_two_workers_three_frames_four_tiles_equal_the_single_process_render(stage_file, reference, client):
    spec = farm.JobSpec(str(stage_file), OPTIONS)
    got = {}
    farm.render_jobs(client, spec, FRAMES, SIZE, 4, lambda frame, images, stats: got.update({frame: images}))
    assert sorted(got) == FRAMES
    for frame in FRAMES:
        assert same_images(got[frame], reference[frame]), frame


def test_threads_reach_the_workers(stage_file, client):
    """-j N is numba's thread count in every task on the workers (numba keeps it per
    thread, so a later job without -j gets the worker's whole pool back)."""
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba sees one thread here: -j 1 would not be told apart")
    for threads, expected in ((1, 1), (None, numba.config.NUMBA_NUM_THREADS)):
        got = []
        spec = farm.JobSpec(str(stage_file), OPTIONS, threads=threads)
        farm.render_jobs(
            client, spec, FRAMES, SIZE, 2, lambda frame, images, stats, got=got: got.append(stats)
        )
        assert len(got) == len(FRAMES) and {stats["threads"] for stats in got} == {expected}, threads


def test_a_worker_killed_mid_job_still_gives_identical_frames(stage_file, reference, client):
    spec = farm.JobSpec(str(stage_file), {**OPTIONS, "seed": 7})
    pids = client.run(os.getpid)
    killed = []

    def kill_one(frame, k):
        if not killed:  # after the first tile, with the others in flight on both workers
            victim = next(iter(pids.values()))
            os.kill(victim, signal.SIGKILL)
            killed.append(victim)

    got = {}
    farm.render_jobs(
        client,
        spec,
        FRAMES,
        SIZE,
        4,
        lambda frame, images, stats: got.update({frame: images}),
        on_tile=kill_one,
    )
    assert killed and killed[0] not in client.run(os.getpid).values()
    for frame in FRAMES:
        assert same_images(got[frame], reference[frame]), frame


def test_the_command_line_on_a_local_cluster(stage_file, reference, tmp_path, capsys):
    argv = [
        "render",
        stage_file,
        "-o",
        tmp_path / "f.$F4.exr",
        "-f",
        "2",
        "--spp",
        2,
        "--seed",
        7,
        "--resolution",
        "24x20",
        "--no-preview",
        "-q",
        "--workers",
        1,
        "--tiles",
        2,
        "-j",
        1,
        "--json",
    ]
    code, out, err = run(argv, capsys)
    assert code == 0, err
    assert np.array_equal(output.read_exr(tmp_path / "f.0002.exr")["beauty"], reference[2.0]["beauty"])
    assert json.loads(out)["threads"] == 1  # -j reached the worker


def test_a_resubmitted_job_renders_only_the_missing_frames(stage_file, reference, tmp_path, capsys, client):
    # --scheduler: the command joins the running cluster (and leaves it running).
    argv = [
        "render",
        stage_file,
        "-o",
        tmp_path / "f.$F4.exr",
        "-f",
        "1-3",
        "--spp",
        2,
        "--seed",
        7,
        "--resolution",
        "24x20",
        "--no-preview",
        "-q",
        "--scheduler",
        client.scheduler.address,
        "--tiles",
        2,
    ]
    code, _, err = run(argv, capsys)
    assert code == 0, err
    kept = {f: (tmp_path / f"f.{f:04d}.exr").stat().st_mtime_ns for f in (1, 3)}
    (tmp_path / "f.0002.exr").unlink()  # as if the job had been stopped before frame 2 published
    code, out, err = run([*argv, "--skip-existing", "--json"], capsys)
    assert code == 0, err
    assert '"skipped": [\n    1.0,\n    3.0\n  ]' in out
    assert {f: (tmp_path / f"f.{f:04d}.exr").stat().st_mtime_ns for f in (1, 3)} == kept
    for frame in FRAMES:
        images = output.read_exr(tmp_path / f"f.{int(frame):04d}.exr")
        assert np.array_equal(images["beauty"], reference[frame]["beauty"]), frame
    assert not [n for n in os.listdir(tmp_path) if n.startswith(".")]  # no temporaries left


def test_wedges_on_a_cluster_equal_the_wedges_rendered_here(tmp_path, capsys, client):
    build_sheet_stage(tmp_path / "s.usda", resolution=(20, 16))
    common = ["--set", "hair:specular:roughness=3,20", "--spp", 1, "-q"]
    code, _, err = run(["wedge", tmp_path / "s.usda", "-o", tmp_path / "here", *common], capsys)
    assert code == 0, err
    code, _, err = run(
        [
            "wedge",
            tmp_path / "s.usda",
            "-o",
            tmp_path / "farm",
            *common,
            "--scheduler",
            client.scheduler.address,
            "--tiles",
            3,
        ],
        capsys,
    )
    assert code == 0, err
    for k in range(2):
        here = output.read_exr(tmp_path / "here" / f"wedge_{k:03d}.exr")
        there = output.read_exr(tmp_path / "farm" / f"wedge_{k:03d}.exr")
        assert same_images(here, there), k
    assert (tmp_path / "farm" / "contact.png").read_bytes() == (
        tmp_path / "here" / "contact.png"
    ).read_bytes()


def test_the_direct_integrators_light_numbers_are_the_path_tracers_hash():
    from usdhair.hashing import pixel_uniforms
    from usdhair.integrators.sampling import pass_key, uniforms

    key = pass_key(3, 5, 0)
    pixels = np.array([0, 1, 7, 123456, 2**40], np.int64)
    assert np.array_equal(pixel_uniforms(key, pixels, 4, 3), uniforms(key, pixels, 4, 3))


def test_validation_errors_on_a_worker_are_reported_as_in_one_process(tmp_path, capsys, client):
    stage = build_sheet_stage(tmp_path / "bad.usda", resolution=(20, 16))
    stage.GetPrimAtPath("/World/Hair").GetAttribute("hair:specular:scale").Set(-1.0)
    stage.Save()
    argv = ["render", tmp_path / "bad.usda", "-o", tmp_path / "bad.exr", "--spp", 1, "-q"]
    code_here, _, err_here = run(argv, capsys)
    code_farm, _, err_farm = run([*argv, "--scheduler", client.scheduler.address, "--tiles", 2], capsys)
    assert code_here == code_farm == 1
    assert "/World/Hair.hair:specular:scale" in err_farm
    assert err_farm == err_here
    assert not (tmp_path / "bad.exr").exists()
