"""usdhair lookdev: the controls come from the schema, the server checks every edit,
the token gates every request, and a saved look renders from the CLI what the edit
renders in memory. The page in a real browser: tests/test_lookdev_browser.py."""

import hashlib
import os
import time

import numpy as np
import pytest

pytest.importorskip("starlette")
pytest.importorskip("httpx2")  # what starlette.testclient drives

from starlette.testclient import TestClient  # noqa: E402
from starlette.websockets import WebSocketDisconnect  # noqa: E402

import usdhair  # noqa: E402,F401  (registers the schema)
from usdhair.lookdev import controls  # noqa: E402
from usdhair.lookdev.commands import frame_path  # noqa: E402

from pxr import Usd  # noqa: E402

ROUGHNESS = "hair:specular:roughness"


@pytest.fixture
def lookdev(sheet_file):
    """A running app over the sheet stage (32 px wide, 2 spp) and its test client."""
    from usdhair.lookdev.app import build_app
    from usdhair.lookdev.live import LiveView
    from usdhair.usd.scene import open_stage

    look_path = str(sheet_file.with_suffix(".look.usda"))
    view = LiveView(open_stage(sheet_file), look_path=look_path, spp=2, width=32)
    app, routes = build_app(view, look_path, "secret-token")
    with TestClient(app) as client:
        yield client, view, routes, look_path
    view.close()


def _post(client, path, body):
    return client.post(path, json=body, headers={"X-Usdhair-Token": "secret-token"})


# ------------------------------------------------------------------ controls from the schema
def test_controls_follow_the_prim_definition():
    definition = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(usdhair.SCHEMA_NAME)
    names = [n for n in definition.GetPropertyNames() if definition.GetAttributeDefinition(n)]
    table = controls.controls()
    assert sorted(table) == sorted(names)
    for name in names:
        attr = definition.GetAttributeDefinition(name)
        control = table[name]
        assert control.group == attr.GetMetadata("displayGroup")
        assert control.label == attr.GetMetadata("displayName")
        hard = (attr.GetMetadata("limits") or {}).get("hard", {})
        if control.kind == "float" and "maximum" in hard:
            assert control.hard[1] == pytest.approx(hard["maximum"])
    grouped = {n for panel in controls.panels() for n in panel["controls"]}
    assert grouped == set(names)
    assert controls.panels()[0]["controls"] == [controls.MODEL_ATTRIBUTE]


def test_model_and_link_decide_what_is_shown():
    table = controls.controls()
    assert table["hair:physical:ior"].models == ("physical",)
    assert table["hair:kajiyaKay:specular:scale"].models == ("kajiyaKay",)
    assert table[ROUGHNESS].models == ("artist",)
    assert table["hair:ms:specular:roughness"].unlinked_only
    assert not table[ROUGHNESS].unlinked_only


@pytest.mark.parametrize(
    "name, value, words",
    [
        (ROUGHNESS, 400.0, "above the hard maximum 90"),
        (ROUGHNESS, -1, "below the hard minimum 0"),
        (ROUGHNESS, "abc", "needs a number"),
        (ROUGHNESS, True, "needs a number"),
        (ROUGHNESS, float("nan"), "finite"),
        ("hair:specular:color", [1, 2], "three numbers"),
        ("hair:specular:color", [1, -0.5, 0], "below the hard minimum"),
        ("hair:multipleScattering:linked", 1, "true or false"),
        ("hair:model", "toon", "not one of artist"),
        ("hair:nothing", 1.0, "not a HairShadingAPI attribute"),
    ],
)
def test_check_edit_refuses(name, value, words):
    with pytest.raises(controls.EditError, match=words):
        controls.check_edit(name, value)


def test_check_edit_converts():
    assert controls.check_edit(ROUGHNESS, 12) == 12.0
    assert controls.check_edit("hair:specular:color", [0, 0.5, 2]) == [0.0, 0.5, 2.0]
    assert controls.check_edit("hair:model", "physical") == "physical"


def test_frame_path():
    assert frame_path("out/turn.####.png", 7) == "out/turn.0007.png"
    assert frame_path("turn.png", 12) == "turn.0012.png"


# ------------------------------------------------------------------ the app
def test_token_is_required(lookdev):
    client, *_ = lookdev
    assert client.get("/").status_code == 403
    assert client.get("/?token=wrong").status_code == 403
    assert client.get("/api/state").status_code == 403
    assert client.get("/static/app.js").status_code == 403
    assert client.get("/render/current.png").status_code == 403
    with pytest.raises(WebSocketDisconnect):
        with client.websocket_connect("/ws") as ws:
            ws.receive_text()
    page = client.get("/?token=secret-token")
    assert page.status_code == 200 and "secret-token" in page.text
    assert client.get("/static/app.js?token=secret-token").status_code == 200


def test_only_own_assets_are_served(lookdev):
    client, *_ = lookdev
    for path in ("/static/index.html", "/static/..%2Fapp.py", "/static/../app.py", "/static/%2Fetc%2Fpasswd"):
        assert client.get(path + "?token=secret-token").status_code == 404


def test_bad_edit_is_a_message_and_the_session_carries_on(lookdev):
    client, view, routes, _ = lookdev
    prim = view.prims[0]
    answer = _post(client, "/api/edit", {"prim": prim, "name": ROUGHNESS, "value": 400})
    assert answer.status_code == 400
    assert "hard maximum 90" in answer.json()["error"]
    assert (
        _post(client, "/api/edit", {"prim": "/etc/passwd", "name": ROUGHNESS, "value": 1}).status_code == 400
    )
    assert _post(client, "/api/edit", {"name": ROUGHNESS}).status_code == 400
    assert client.post("/api/edit?token=secret-token", content=b"not json").status_code == 400
    assert view.look.state() == {}
    ok = _post(client, "/api/edit", {"prim": prim, "name": ROUGHNESS, "value": 20})
    assert ok.status_code == 200 and ok.json()["state"]["values"][ROUGHNESS] == 20.0
    frame = view.wait_for(generation=view.generation)
    assert frame.png.startswith(b"\x89PNG")


def test_frames_stream_over_the_websocket(lookdev):
    client, view, *_ = lookdev
    view.wait_for(1)
    with client.websocket_connect("/ws?token=secret-token") as ws:
        meta = ws.receive_json()
        assert meta["type"] == "frame" and meta["spp"] >= 1
        assert ws.receive_bytes().startswith(b"\x89PNG")


def test_edit_changes_the_image_and_undo_restores_it(lookdev):
    client, view, *_ = lookdev
    prim = view.prims[0]
    before = view.wait_for().png
    _post(client, "/api/edit", {"prim": prim, "name": "hair:specular:scale", "value": 3.0})
    edited = view.wait_for(generation=view.generation).png
    assert edited != before
    state = _post(client, "/api/undo", {}).json()["state"]
    assert state["values"]["hair:specular:scale"] == pytest.approx(0.05)
    assert not state["canUndo"] and state["canRedo"]
    assert view.wait_for(generation=view.generation).png == before
    state = _post(client, "/api/redo", {}).json()["state"]
    assert state["values"]["hair:specular:scale"] == 3.0


def test_slider_gesture_is_one_undo_step(lookdev):
    client, view, *_ = lookdev
    prim = view.prims[0]
    for value in (10, 11, 12):
        _post(client, "/api/edit", {"prim": prim, "name": ROUGHNESS, "value": value, "gesture": "g1"})
    state = _post(client, "/api/undo", {}).json()["state"]
    assert state["values"][ROUGHNESS] == pytest.approx(7.0) and not state["canUndo"]


def test_save_writes_a_look_the_cli_validates_and_renders(lookdev, sheet_file, tmp_path):
    from usdhair import cli
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.output import read_exr
    from usdhair.rendering.session import RenderSession

    client, view, _, look_path = lookdev
    prim = view.prims[0]
    source_digest = hashlib.sha256(sheet_file.read_bytes()).hexdigest()
    for name, value in ((ROUGHNESS, 18.0), ("hair:transmission:color", [0.2, 0.5, 0.9])):
        assert _post(client, "/api/edit", {"prim": prim, "name": name, "value": value}).status_code == 200
    saved = _post(client, "/api/save", {}).json()
    assert saved["result"] == look_path and not saved["state"]["modified"]
    assert hashlib.sha256(sheet_file.read_bytes()).hexdigest() == source_digest
    assert not [n for n in os.listdir(tmp_path) if n.endswith(".tmp")]

    assert cli.main(["validate", look_path]) == 0
    out = tmp_path / "look.exr"
    assert cli.main(["render", look_path, "--spp", "2", "-o", str(out), "--no-preview", "-q"]) == 0

    # The same edits authored straight into the source stage, rendered in memory.
    stage = Usd.Stage.Open(str(sheet_file))
    stage.GetPrimAtPath(prim).GetAttribute(ROUGHNESS).Set(18.0)
    from pxr import Gf

    stage.GetPrimAtPath(prim).GetAttribute("hair:transmission:color").Set(Gf.Vec3f(0.2, 0.5, 0.9))
    with RenderSession(stage, RenderOptions(spp=2)) as session:
        expected = session.render()["beauty"]
    np.testing.assert_array_equal(read_exr(out)["beauty"], expected)


def test_contact_sheet_is_nine_tiles(lookdev):
    client, view, *_ = lookdev
    answer = client.get("/contact-sheet.png?token=secret-token")
    assert answer.status_code == 200 and answer.content.startswith(b"\x89PNG")
    width, height = int.from_bytes(answer.content[16:20], "big"), int.from_bytes(answer.content[20:24], "big")
    assert width == 3 * 192 and height == 3 * 192  # the sheet stage is square


def test_turntable_writes_every_frame(sheet_file, tmp_path):
    from usdhair import cli

    pattern = str(tmp_path / "turn.####.png")
    assert (
        cli.main(
            [
                "turntable",
                str(sheet_file),
                "--frames",
                "3",
                "--spp",
                "1",
                "--width",
                "24",
                "-o",
                pattern,
                "-q",
            ]
        )
        == 0
    )
    frames = sorted(p.name for p in tmp_path.glob("turn.*.png"))
    assert frames == ["turn.0001.png", "turn.0002.png", "turn.0003.png"]
    assert (tmp_path / "turn.0001.png").read_bytes() != (tmp_path / "turn.0002.png").read_bytes()


def test_turntable_bad_rig_is_one_line(sheet_file, tmp_path, capsys):
    from usdhair import cli

    assert cli.main(["turntable", str(sheet_file), "--rig", "disco", "-o", str(tmp_path / "t.png")]) == 2
    assert "unknown light rig 'disco'" in capsys.readouterr().err


def test_rigs_and_orbit_change_only_the_session_layer(lookdev, sheet_file):
    client, view, _, look_path = lookdev
    source = sheet_file.read_bytes()
    assert _post(client, "/api/rig", {"rig": "dome"}).status_code == 200
    view.wait_for(generation=view.generation)
    assert [light.kind for light in view.session.scene.lights] == ["dome"]
    assert _post(client, "/api/rig", {"rig": "stage"}).status_code == 200
    view.wait_for(generation=view.generation)
    assert [light.prim_path for light in view.session.scene.lights] == ["/World/Key"]
    assert _post(client, "/api/rig", {"rig": "../../etc"}).status_code == 400

    before = view.session.scene.camera.to_world.copy()
    assert _post(client, "/api/orbit", {"yaw": 90, "pitch": 0}).status_code == 200
    view.wait_for(generation=view.generation)
    after = view.session.scene.camera.to_world
    assert not np.allclose(before, after)
    assert _post(client, "/api/orbit", {"yaw": "x"}).status_code == 400
    assert _post(client, "/api/orbit", {"zoom": 0}).status_code == 400
    assert view.look.state() == {} and sheet_file.read_bytes() == source


def test_lookdev_bad_input_is_one_line(tmp_path, capsys):
    from usdhair import cli

    assert cli.main(["lookdev", str(tmp_path / "missing.usda"), "--no-browser"]) == 2
    err = capsys.readouterr().err
    assert "missing.usda: no such file" in err and "Traceback" not in err
    bad_look = tmp_path / "bad.look.usda"
    bad_look.write_text('#usda 1.0\nover "World" {\n')
    from conftest import build_sheet_stage

    build_sheet_stage(tmp_path / "s.usda")
    assert (
        cli.main(
            ["turntable", str(tmp_path / "s.usda"), "--look", str(bad_look), "-o", str(tmp_path / "t.png")]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "bad.look.usda: cannot read the look layer" in err and "Traceback" not in err


def test_frames_are_the_preview_png(tmp_path):
    """The page's frames: the preview's display transform, PNG-encoded losslessly."""
    from usdhair.lookdev import frames
    from usdhair.rendering import output
    from usdhair.rendering.output import working_space

    rng = np.random.default_rng(1)
    rgb = (rng.random((20, 30, 3)) * 2.0).astype(np.float32)
    rgb[:8] = 0.0
    rgb[9, 4] = (np.nan, 0.3, np.inf)
    expected = np.floor(
        np.clip(output.display_transform(rgb, source_colorspace=working_space()), 0.0, 1.0) * 255.0 + 0.5
    ).astype(np.uint8)
    display = frames.to_display(rgb)
    np.testing.assert_array_equal(display, expected)
    path = tmp_path / "frame.png"
    path.write_bytes(frames.encode_png(display))
    import OpenImageIO as oiio

    decoded = oiio.ImageBuf(str(path)).get_pixels(oiio.UINT8)
    np.testing.assert_array_equal(decoded, display)
    # A frame large enough for the view to run in parts on several threads: the same.
    big = (rng.random((frames.PARALLEL_PIXELS // 200 + 8, 200, 3)) * 2.0).astype(np.float32)
    expected = np.floor(
        np.clip(output.display_transform(big, source_colorspace=working_space()), 0.0, 1.0) * 255.0 + 0.5
    ).astype(np.uint8)
    np.testing.assert_array_equal(frames.to_display(big), expected)


def test_saved_look_loads_back_and_undo_of_a_load_is_empty(sheet_file, tmp_path):
    from usdhair.lookdev.look_layer import LookLayer

    stage = Usd.Stage.Open(str(sheet_file))
    look = LookLayer(stage)
    look.set("/World/Hair", ROUGHNESS, 21.0)
    look.set("/World/Hair", "hair:model", "kajiyaKay")
    path = str(tmp_path / "sheet.look.usda")
    look.save(path)
    again = LookLayer(Usd.Stage.Open(str(sheet_file)), path)
    assert again.state() == look.state() and not again.modified and not again.can_undo
    assert again.value("/World/Hair", ROUGHNESS) == 21.0
    # The saved text holds the edits only, over the source as its sublayer.
    text = open(path).read()
    assert "@sheet.usda@" in text and text.count("hair:") == 2


def test_a_change_shows_a_coarse_image_first(sheet_file, monkeypatch):
    """The first frames of a change are the coarse ones (one sample per 4x4, then per 2x2
    pixels, shown at full size, spp 0); the first full batch replaces them, and a shading
    edit re-shades the kept coarse passes instead of tracing them again."""
    from usdhair.lookdev import live
    from usdhair.lookdev.live import LiveView
    from usdhair.usd.scene import open_stage

    monkeypatch.setattr(live, "FAST_FULL_SECONDS", 0.0)  # no change counts as fast
    view = LiveView(open_stage(sheet_file), spp=2, width=32, coarse=(4, 2))
    try:
        mine = _edit_frames(view, 20.0)
        assert [f.coarse for f, _ in mine[:2]] == [4, 2] and mine[0][0].spp == mine[1][0].spp == 0
        assert all(f.coarse == 1 and f.spp >= 1 for f, _ in mine[2:]) and mine[-1][0].spp == 2
        coarse = view.session.reshade.counts  # the coarse pass of the edit came from the cache
        assert coarse["primary_reused"] > 0
        assert view.first_work["camera_rays"] == 0
        width, height = view.resolution
        image = mine[1][1]
        assert image.shape[:2] == (height, width) and image.max() > 0
        assert np.array_equal(image[0::2, 0::2], image[1::2, 1::2])  # 2x2 blocks
        assert np.array_equal(mine[0][1][0::4, 0::4], mine[0][1][3::4, 3::4])  # 4x4 blocks
        assert not np.array_equal(mine[-1][1][0::2, 0::2], mine[-1][1][1::2, 1::2])
    finally:
        view.close()


def _edit_frames(view, roughness):
    """(frame, image) of every frame a specular roughness edit publishes, once the view
    has converged before it (recorded in the worker, under its lock)."""
    frames = []
    view.subscribe(lambda: frames.append((view.frame, view.image())))
    view.wait_for()
    frames.clear()
    view.change(view.look.set, view.prims[0], ROUGHNESS, roughness)
    generation = view.generation
    _wait_recorded(view, generation, lambda: [f for f, _ in frames])
    return [(f, image) for f, image in frames if f.generation == generation]


def _wait_recorded(view, generation, recorded):
    """``view.wait_for(generation=...)``, then until the listener has recorded that frame
    (``recorded()``: the frames seen): the worker publishes a frame, then calls them."""
    final = view.wait_for(generation=generation)
    deadline = time.monotonic() + 30
    while not any(f.version == final.version for f in recorded()) and time.monotonic() < deadline:
        time.sleep(0.005)


def _coarse_then_full(factors):
    """The coarse factors of a change's frames, its full-size frames (a preview and the
    photon map's image after it) counted once."""
    return [c for i, c in enumerate(factors) if c != 1 or 1 not in factors[:i]]


def test_an_edit_in_the_same_view_refines_the_last_looks_preview_then_shows_the_map(sheet_file):
    """A linked edit under --ms photons: the preview from the last look's knot reads is
    refined to the target like an image (each a re-shade), then replaced at once by the
    new map's image with as many samples: the image a view opened on the edited stage shows."""
    from usdhair.lookdev.live import LiveView
    from usdhair.usd.scene import open_stage

    def opened():
        return LiveView(open_stage(sheet_file), spp=4, width=32, coarse=())

    view, fresh = opened(), None
    try:
        mine = _edit_frames(view, 20.0)
        assert [(f.spp, f.preview) for f, _ in mine] == [(1, True), (2, True), (4, True), (4, False)]
        fresh = opened()
        fresh.change(fresh.look.set, fresh.prims[0], ROUGHNESS, 20.0)
        fresh.wait_for(generation=fresh.generation)
        np.testing.assert_array_equal(mine[-1][1], fresh.image())
        assert not np.array_equal(mine[-1][1], mine[-2][1])  # the preview was not the map's image
    finally:
        view.close()
        if fresh is not None:
            fresh.close()


def test_a_change_whose_work_was_fast_skips_the_coarse_images(sheet_file, monkeypatch):
    """A kind of change whose first full-size sample has always come within
    FAST_FULL_SECONDS shows that sample first (coarse images would only delay it); the
    first change of a kind, or a kind that was once slow, starts coarse, unless it only
    shades again and the last batch's shading was fast. The kind is the work pending and
    what the sync kept (RenderSession.kept)."""
    from usdhair.lookdev import live
    from usdhair.usd.scene import open_stage

    monkeypatch.setattr(live, "FAST_FULL_SECONDS", 3600.0)  # every change counts as fast
    view = live.LiveView(open_stage(sheet_file), spp=1, width=32, coarse=(4, 2))
    frames = []
    view.subscribe(lambda: frames.append(view.frame))
    try:
        view.wait_for()

        def first_frames(value):
            frames.clear()
            view.change(view.look.set, view.prims[0], ROUGHNESS, value)
            generation = view.generation
            _wait_recorded(view, generation, lambda: frames)
            return _coarse_then_full([f.coarse for f in frames if f.generation == generation])

        # No such edit measured yet: under --ms photons a parameter edit only shades again,
        # judged by the last batch's shading phases (slow here, then fast).
        monkeypatch.setattr(view, "_shade_seconds", 7200.0)
        assert first_frames(20.0) == [4, 2, 1]
        assert first_frames(21.0) == [1]  # the last one's full sample was fast
        # An edit that keeps other work (the crossing tables) has a history of its own; the
        # first of it only shades again: judged by the last batch's shading phases.
        density = "hair:multipleScattering:forwardDensity"
        for expected, value in (([1], 0.6), ([1], 0.7)):
            frames.clear()
            view.change(view.look.set, view.prims[0], density, value)
            generation = view.generation
            _wait_recorded(view, generation, lambda: frames)
            assert _coarse_then_full([f.coarse for f in frames if f.generation == generation]) == expected
            assert "crossing tables" in view.session.kept
        monkeypatch.setattr(live, "FAST_FULL_SECONDS", 0.0)  # ... and now counts as slow
        assert first_frames(22.0) == [4, 2, 1]
        view._full_seconds[view._kinds] = 7200.0  # a slow change of the kind, remembered
        monkeypatch.setattr(live, "FAST_FULL_SECONDS", 3600.0)
        assert first_frames(23.0) == [4, 2, 1]
        # A light's intensity (its samples aim as before) has a record of its own, and a
        # moved light or rig another: it walks every shadow again.
        from pxr import UsdLux

        def light_frames(apply, *args):
            frames.clear()
            view.change(apply, *args)
            generation = view.generation
            _wait_recorded(view, generation, lambda: frames)
            return _coarse_then_full([f.coarse for f in frames if f.generation == generation])

        def brighter():
            for prim in view.stage.Traverse():
                if prim.HasAPI(UsdLux.LightAPI):
                    attr = UsdLux.LightAPI(prim).GetIntensityAttr()
                    attr.Set(float(attr.Get() or 1.0) * 1.25)
                    return

        monkeypatch.setattr(view, "_shade_seconds", 7200.0)  # a slow shading, last measured
        assert light_frames(brighter) == [4, 2, 1]
        assert view.session.kept == {"light directions"}
        assert light_frames(brighter) == [1]
        assert light_frames(view.staging.set_rig, "lookdev:left") == [4, 2, 1]
        assert "light directions" not in view.session.kept
        # A camera edit keeps them however fast the last one was: it traces every pass.
        for _ in range(2):
            frames.clear()
            view.change(view.staging.orbit, 10.0, 0.0)
            generation = view.generation
            _wait_recorded(view, generation, lambda: frames)
            assert _coarse_then_full([f.coarse for f in frames if f.generation == generation]) == [4, 2, 1]
    finally:
        view.close()


def test_coarse_factors_follow_the_view_width():
    from usdhair.lookdev.live import coarse_factors

    assert coarse_factors(512) == (4, 2) and coarse_factors(1024) == (8, 4, 2)
    assert coarse_factors(256) == (2,) and coarse_factors(255) == () and coarse_factors(32) == ()


def test_the_view_is_the_sample_weighted_mean_of_its_batches(sheet_file):
    """The shown image is its batches' images averaged with their sample counts as weights
    (accumulated in place in float64): batches of 1, 1 and 2 samples, seed + k · stride."""
    from usdhair.lookdev import live
    from usdhair.usd.scene import open_stage

    view = live.LiveView(open_stage(sheet_file), spp=4, width=32, coarse=(), ms="dual")
    try:
        view.wait_for()
        shown = {aov: view.image(aov) for aov in ("beauty", "specular")}

        def batches():
            total = {}
            for k, n in enumerate((1, 1, 2)):
                view.options.spp, view.options.seed = n, view.seed + k * live.SEED_STRIDE
                images = view.session.render()
                for aov in shown:
                    total[aov] = total.get(aov, 0.0) + images[aov].astype(np.float64) * n
            return total

        expected = view.read(batches)
        for aov, image in shown.items():
            np.testing.assert_array_equal(image, (expected[aov] / 4).astype(np.float32))
    finally:
        view.close()
