"""Serving the look-dev app: the listening socket, and a server on a background thread
(for the browser test, the screenshot script and the benchmark)."""

from __future__ import annotations

import secrets
import socket
import threading

from usdhair.errors import UsdHairError


def listen(host: str, port: int) -> socket.socket:
    """A TCP socket bound to ``host:port`` (port 0: any free one) and listening, so the
    URL can be printed before the server loop starts: connections queue meanwhile."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as error:
        sock.close()
        raise UsdHairError(f"cannot listen on {host}:{port}: {error.strerror}") from None
    sock.listen(64)
    return sock


class BackgroundServer:
    """``with BackgroundServer(view, look_path) as server:`` serves the app on
    127.0.0.1 from a thread; ``server.url`` carries the token."""

    def __init__(self, view, look_path: str):
        import uvicorn

        from usdhair.lookdev.app import build_app

        self.token = secrets.token_urlsafe(24)
        app, self.routes = build_app(view, look_path, self.token)
        self.sock = listen("127.0.0.1", 0)
        port = self.sock.getsockname()[1]
        self.base = f"http://127.0.0.1:{port}"
        self.url = f"{self.base}/?token={self.token}"
        self.server = uvicorn.Server(uvicorn.Config(app, log_level="warning", ws="websockets-sansio"))
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [self.sock]},
                                       name="usdhair-lookdev-server", daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.server.should_exit = True
        self.thread.join(timeout=10)
        self.sock.close()
