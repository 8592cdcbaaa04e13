"""The look-dev web app (Starlette): the page, its JSON API and the frame WebSocket.

Safety: every request and the WebSocket must carry the session's random token (``?token=``
or the ``X-Usdhair-Token`` header), checked before routing; the app serves only its own
files (a fixed table, never a path from the request) and renders held in memory; the
look is saved only to the path given on the command line. Every edit is checked by
``controls.check_edit`` on the server; a refused or failed request answers
``{"error": message}`` for the page and the session carries on.
"""

from __future__ import annotations

import asyncio
import hmac
import json
import logging
import os
from urllib.parse import parse_qs

from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import HTMLResponse, JSONResponse, Response
from starlette.routing import Route, WebSocketRoute
from starlette.websockets import WebSocket, WebSocketDisconnect

from usdhair.errors import UsdHairError
from usdhair.lookdev import controls, frames, staging

STATIC = os.path.join(os.path.dirname(__file__), "static")
ASSETS = {"app.js": "text/javascript", "app.css": "text/css"}  # the only files served
TOKEN_HEADER = "x-usdhair-token"
log = logging.getLogger("usdhair.lookdev")


class TokenGate:
    """ASGI middleware: refuse any HTTP request or WebSocket without the token."""

    def __init__(self, app, token: str):
        self.app = app
        self.token = token.encode()

    def _presented(self, scope) -> bytes:
        query = parse_qs(scope.get("query_string", b"").decode("latin-1"))
        if "token" in query:
            return query["token"][0].encode()
        for name, value in scope.get("headers", []):
            if name == TOKEN_HEADER.encode():
                return value
        return b""

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket") or hmac.compare_digest(
            self._presented(scope), self.token
        ):
            return await self.app(scope, receive, send)
        if scope["type"] == "websocket":
            await send({"type": "websocket.close", "code": 1008})
            return
        response = Response(
            "forbidden: this look-dev session needs its token (see the URL printed by usdhair lookdev)\n",
            status_code=403,
            media_type="text/plain",
        )
        await response(scope, receive, send)


class LookdevApp:
    """The routes over one ``LiveView`` and the path its look is saved to."""

    def __init__(self, view, look_path: str, token: str):
        self.view = view
        self.look_path = os.path.abspath(look_path)
        self.token = token
        self.prim = view.prims[0] if view.prims else None
        self.snapshot = None  # (png, look state): the A side of the wipe

    # -- helpers ----------------------------------------------------------------------------
    async def _call(self, fn, *args, change=True):
        """Run a stage operation off the event loop; errors become page messages."""
        try:
            run = self.view.change if change else self.view.read
            result = await run_in_threadpool(run, fn, *args)
        except (controls.EditError, UsdHairError) as error:
            return JSONResponse({"error": str(error)}, status_code=400)
        except Exception as error:  # never take the session down with one request
            log.exception("look-dev request failed")
            return JSONResponse(
                {"error": f"internal error: {type(error).__name__}: {error}"}, status_code=500
            )
        return JSONResponse({"ok": True, "result": result, "state": await self._state()})

    async def _body(self, request: Request) -> dict:
        try:
            body = await request.json()
        except (ValueError, UnicodeDecodeError):
            return {}
        return body if isinstance(body, dict) else {}

    def _values(self):
        if self.prim is None:
            return {}
        return {name: self.view.look.value(self.prim, name) for name in controls.controls()}

    async def _state(self) -> dict:
        view = self.view

        def read():
            return {
                "prim": self.prim,
                "prims": view.prims,
                "values": self._values(),
                "canUndo": view.look.can_undo,
                "canRedo": view.look.can_redo,
                "modified": view.look.modified,
                "lookPath": self.look_path,
                "aov": view.aov,
                "rig": view.staging.rig,
                "hasSnapshot": self.snapshot is not None,
                "view": {
                    "yaw": view.staging.yaw,
                    "pitch": view.staging.pitch,
                    "distance": view.staging.distance,
                },
            }

        return await run_in_threadpool(view.read, read)

    # -- routes -----------------------------------------------------------------------------
    async def index(self, request):
        with open(os.path.join(STATIC, "index.html"), encoding="utf-8") as stream:
            html = stream.read()
        # no-referrer: the token in the URL must not leak to a link the page opens.
        return HTMLResponse(
            html.replace("__TOKEN__", self.token),
            headers={"Cache-Control": "no-store", "Referrer-Policy": "no-referrer"},
        )

    async def asset(self, request):
        name = request.path_params["name"]
        if name not in ASSETS:
            return Response("not found\n", status_code=404, media_type="text/plain")
        with open(os.path.join(STATIC, name), "rb") as stream:
            return Response(stream.read(), media_type=ASSETS[name])

    async def schema(self, request):
        from usdhair.rendering.film import BEAUTY, COMPONENTS

        return JSONResponse(
            {**controls.description(), "aovs": [BEAUTY, *COMPONENTS], "rigs": staging.rig_names()}
        )

    async def state(self, request):
        return JSONResponse(await self._state())

    async def edit(self, request):
        body = await self._body(request)
        prim = body.get("prim", self.prim)
        if prim not in self.view.prims:
            return JSONResponse({"error": f"{prim!r} is not a curves prim of this stage"}, status_code=400)
        return await self._call(
            self.view.look.set, prim, body.get("name"), body.get("value"), body.get("gesture")
        )

    async def select(self, request):
        body = await self._body(request)
        if body.get("prim") not in self.view.prims:
            return JSONResponse(
                {"error": f"{body.get('prim')!r} is not a curves prim of this stage"}, status_code=400
            )
        self.prim = body["prim"]
        return JSONResponse({"ok": True, "state": await self._state()})

    async def undo(self, request):
        return await self._call(lambda: self.view.look.undo() is not None)

    async def redo(self, request):
        return await self._call(lambda: self.view.look.redo() is not None)

    async def save(self, request):
        return await self._call(self.view.look.save, self.look_path, change=False)

    async def aov(self, request):
        body = await self._body(request)
        return await self._call(self.view.set_aov, body.get("aov"), change=False)

    async def rig(self, request):
        body = await self._body(request)
        name = body.get("rig")
        if name not in staging.rig_names():
            return JSONResponse({"error": f"unknown light rig {name!r}"}, status_code=400)
        return await self._call(self.view.staging.set_rig, name)

    async def orbit(self, request):
        body = await self._body(request)
        try:
            d_yaw, d_pitch = float(body.get("yaw", 0.0)), float(body.get("pitch", 0.0))
            zoom = float(body.get("zoom", 1.0))
        except (TypeError, ValueError):
            return JSONResponse({"error": "orbit needs numbers yaw, pitch, zoom"}, status_code=400)
        if not all(map(lambda v: abs(v) < 1e6, (d_yaw, d_pitch))) or not 0.05 < zoom < 20.0:
            return JSONResponse({"error": "orbit values out of range"}, status_code=400)
        if body.get("home"):
            return await self._call(self.view.staging.reset_view)
        return await self._call(self.view.staging.orbit, d_yaw, d_pitch, zoom)

    async def keep_a(self, request):
        frame = self.view.frame
        if frame is None:
            return JSONResponse({"error": "no image yet"}, status_code=400)
        look = await run_in_threadpool(self.view.read, self.view.look.state)
        self.snapshot = (frame.png, look)
        return JSONResponse({"ok": True, "state": await self._state()})

    async def swap_a(self, request):
        """Make A the current look and keep the current one as A."""
        if self.snapshot is None:
            return JSONResponse({"error": "keep a look as A first"}, status_code=400)
        frame = self.view.frame
        current = await run_in_threadpool(self.view.read, self.view.look.state)
        png, look = self.snapshot
        response = await self._call(self.view.look.restore, look)
        if response.status_code == 200 and frame is not None:
            self.snapshot = (frame.png, current)
        return response

    async def render_png(self, request):
        which = request.path_params["which"]
        if which == "current" and self.view.frame is not None:
            png = self.view.frame.png
        elif which == "a" and self.snapshot is not None:
            png = self.snapshot[0]
        else:
            return Response("no image\n", status_code=404, media_type="text/plain")
        return Response(png, media_type="image/png", headers={"Cache-Control": "no-store"})

    async def contact_sheet(self, request):
        try:
            png = await run_in_threadpool(self.view.change, contact_sheet, self.view)
        except UsdHairError as error:
            return JSONResponse({"error": str(error)}, status_code=400)
        return Response(
            png,
            media_type="image/png",
            headers={"Content-Disposition": 'inline; filename="contact_sheet.png"'},
        )

    async def frames_socket(self, websocket: WebSocket):
        await websocket.accept()
        loop = asyncio.get_running_loop()
        event = asyncio.Event()

        def wake():
            loop.call_soon_threadsafe(event.set)

        self.view.subscribe(wake)
        sent = 0
        try:
            while True:
                frame = self.view.frame
                if frame is not None and frame.version != sent:
                    sent = frame.version
                    await websocket.send_text(
                        json.dumps(
                            {
                                "type": "frame",
                                "version": frame.version,
                                "generation": frame.generation,
                                "spp": frame.spp,
                                "target": frame.target_spp,
                                "seconds": frame.seconds,
                                "preview": frame.preview,
                                "coarse": frame.coarse,
                                "aov": frame.aov,
                                "warnings": frame.warnings[:5],
                                "error": self.view.error,
                            }
                        )
                    )
                    await websocket.send_bytes(frame.png)
                elif self.view.error:
                    await websocket.send_text(json.dumps({"type": "error", "error": self.view.error}))
                event.clear()
                try:
                    await asyncio.wait_for(event.wait(), timeout=5.0)
                except TimeoutError:
                    pass
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            self.view.unsubscribe(wake)

    def routes(self):
        return [
            Route("/", self.index),
            Route("/static/{name}", self.asset),
            Route("/api/schema", self.schema),
            Route("/api/state", self.state),
            Route("/api/edit", self.edit, methods=["POST"]),
            Route("/api/select", self.select, methods=["POST"]),
            Route("/api/undo", self.undo, methods=["POST"]),
            Route("/api/redo", self.redo, methods=["POST"]),
            Route("/api/save", self.save, methods=["POST"]),
            Route("/api/aov", self.aov, methods=["POST"]),
            Route("/api/rig", self.rig, methods=["POST"]),
            Route("/api/orbit", self.orbit, methods=["POST"]),
            Route("/api/keep-a", self.keep_a, methods=["POST"]),
            Route("/api/swap-a", self.swap_a, methods=["POST"]),
            Route("/render/{which}.png", self.render_png),
            Route("/contact-sheet.png", self.contact_sheet),
            WebSocketRoute("/ws", self.frames_socket),
        ]


def contact_sheet(view, spp: int = 4, width: int = 192) -> bytes:
    """The current look under each of the nine look-dev directions, 3×3, as PNG (in
    ``usdhair.groom.LOOKDEV_LIGHTS`` order, row by row). Runs with the view paused."""
    rigs = [name for name in staging.rig_names() if name.startswith("lookdev:")]
    previous_rig, options = view.staging.rig, view.options
    saved = (options.spp, options.seed, options.resolution)
    height = max(1, round(width * view.resolution[1] / view.resolution[0]))
    tiles = []
    try:
        options.spp, options.seed, options.resolution = spp, view.seed, (width, height)
        for name in rigs:
            view.staging.set_rig(name)
            tiles.append(frames.to_display(view.session.render()["beauty"][..., :3]))
    finally:
        options.spp, options.seed, options.resolution = saved
        view.staging.set_rig(previous_rig)
    return frames.encode_png(frames.tile(tiles, 3))


def build_app(view, look_path: str, token: str):
    """The ASGI app: the routes behind the token gate."""
    app = LookdevApp(view, look_path, token)
    return TokenGate(Starlette(routes=app.routes()), token), app
