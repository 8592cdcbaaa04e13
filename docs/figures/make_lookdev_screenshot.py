"""Make docs/figures/lookdev.png: the look-dev page on the bundled straight groom, with
look A (the stage's look) wiped against an edited look B.

    .venv/bin/python docs/figures/make_lookdev_screenshot.py

Needs /usr/bin/chromium (Debian's package) and the playwright Python package; the
look layer goes to a temporary directory, so the example is untouched.
"""

import json
import os
import sys
import tempfile
import urllib.request

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))


def post(server, path, body):
    request = urllib.request.Request(f"{server.base}{path}?token={server.token}",
                                     data=json.dumps(body).encode(), method="POST",
                                     headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(request) as response:
        return json.load(response)


def main() -> int:
    from playwright.sync_api import sync_playwright

    from usdhair.lookdev import browser
    from usdhair.lookdev.live import LiveView
    from usdhair.lookdev.server import BackgroundServer
    from usdhair.usd.scene import open_stage

    reason = browser.missing()
    if reason:
        print(f"make_lookdev_screenshot: {reason}", file=sys.stderr)
        return 1
    stage = open_stage(os.path.join(ROOT, "examples", "straight.usda"))
    with tempfile.TemporaryDirectory() as tmp:
        look_path = os.path.join(tmp, "straight.look.usda")
        view = LiveView(stage, look_path=look_path, spp=16, width=512)
        try:
            with BackgroundServer(view, look_path) as server:
                prim = view.prims[0]
                view.wait_for(timeout=1800)
                post(server, "/api/keep-a", {})
                for name, value in (("hair:transmission:color", [0.95, 0.8, 0.45]),
                                    ("hair:subspecular:color", [0.9, 0.7, 0.4]),
                                    ("hair:transmission:scale", 4.0)):
                    post(server, "/api/edit", {"prim": prim, "name": name, "value": value})
                view.wait_for(generation=view.generation, timeout=1800)
                with sync_playwright() as p:
                    chromium = browser.launch(p)
                    page = chromium.new_page(viewport={"width": 1280, "height": 760})
                    page.set_default_timeout(600_000)
                    page.goto(server.url)
                    page.wait_for_selector("body[data-ready='1'][data-spp='16']")
                    page.locator("#image-a").evaluate(
                        "(img, src) => { img.src = src; }", f"/render/a.png?token={server.token}")
                    page.locator("#wipe").fill("50")
                    page.locator("#wipe").dispatch_event("input")
                    page.wait_for_timeout(300)
                    page.screenshot(path=os.path.join(HERE, "lookdev.png"))
                    chromium.close()
        finally:
            view.close()
    print(os.path.join(HERE, "lookdev.png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
