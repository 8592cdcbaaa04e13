"""The look-dev page in a real browser: headless Chromium (Debian's package) driven by
Playwright. The page loads and shows a frame, dragging a slider updates the image, an
out-of-range typed value shows the server's message, Save writes a look layer that
``usdhair validate`` accepts; a request without the token is refused."""

import time

import pytest

from usdhair.lookdev import browser

pytestmark = pytest.mark.skipif(browser.missing() is not None, reason=str(browser.missing()))


@pytest.fixture
def served(sheet_file):
    from usdhair.lookdev.live import LiveView
    from usdhair.lookdev.server import BackgroundServer
    from usdhair.usd.scene import open_stage

    look_path = str(sheet_file.with_suffix(".look.usda"))
    view = LiveView(open_stage(sheet_file), look_path=look_path, spp=2, width=96)
    view.wait_for(1)    # compiled and rendering before the browser starts its clock
    with BackgroundServer(view, look_path) as server:
        yield server, view, look_path
    view.close()


def test_page_in_chromium(served):
    from playwright.sync_api import expect, sync_playwright

    from usdhair import cli

    server, view, look_path = served
    with sync_playwright() as p:
        chromium = browser.launch(p)
        try:
            page = chromium.new_page()
            page.set_default_timeout(15000)
            errors = []
            page.on("pageerror", lambda error: errors.append(str(error)))
            assert page.goto(server.base + "/").status == 403          # no token
            assert page.goto(server.base + "/?token=nope").status == 403

            page.goto(server.url)
            page.wait_for_selector("body[data-ready='1'][data-frame-version]")
            expect(page.locator("details[data-group='Specular'] summary")).to_have_text("Specular")
            expect(page.locator(".control[data-name='hair:physical:ior']")).to_be_hidden()
            before = page.locator("#live").screenshot()
            generation = int(page.locator("body").get_attribute("data-generation"))

            # Drag the Specular Scale slider to its right end with the mouse.
            slider = page.locator(".control[data-name='hair:specular:scale'] input[type=range]")
            slider.scroll_into_view_if_needed()
            box = slider.bounding_box()
            page.mouse.move(box["x"] + 2, box["y"] + box["height"] / 2)
            page.mouse.down()
            page.mouse.move(box["x"] + box["width"] - 1, box["y"] + box["height"] / 2, steps=5)
            page.mouse.up()
            assert not errors
            key = (view.prims[0], "hair:specular:scale")
            page.wait_for_function("true")   # let the page's queued edits go out
            deadline = time.monotonic() + 10
            while view.look.state().get(key, 0.0) < 3.0 and time.monotonic() < deadline:
                time.sleep(0.05)
            assert view.look.state()[key] > 3.0
            generation = max(generation + 1, view.generation)
            page.wait_for_function(
                f"Number(document.body.dataset.generation) >= {generation} && "
                f"Number(document.body.dataset.spp) >= 2")
            page.wait_for_timeout(200)   # the <img> decodes the last frame
            assert page.locator("#live").screenshot() != before

            entry = page.locator(".control[data-name='hair:specular:roughness'] input[type=number]")
            entry.fill("400")
            entry.press("Enter")
            expect(page.locator("#message")).to_contain_text("above the hard maximum 90")
            expect(page.locator(".control[data-name='hair:specular:roughness']")).to_have_class("control invalid")

            page.locator("#save").click()
            expect(page.locator("#message")).to_contain_text("saved the look to")
        finally:
            chromium.close()
    assert cli.main(["validate", look_path]) == 0
