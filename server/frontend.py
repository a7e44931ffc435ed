"""The browser dashboard (frontend/) as static files: the page at "/", uPlot at "/vendor/uplot/".

Mounted after the API routers, so every /api route (and FastAPI's /docs, /openapi.json)
wins. No build step: the files are served as they are in the checkout. uPlot comes from the
npm registry into frontend/node_modules (`npm ci` in frontend/, which `./run` does); a
server started without it still serves the page, and the vendor route then answers a stub
module whose default export is null, so the page loads and says "uPlot missing: run ./run
once" instead of failing on a 404. The files are public: they hold no data, and with an
operator token the page asks for it before it calls the API.
"""

from __future__ import annotations

import logging
from pathlib import Path

from fastapi import FastAPI
from starlette.requests import Request
from starlette.responses import HTMLResponse, Response
from starlette.routing import Route, Router
from starlette.staticfiles import StaticFiles
from starlette.types import Receive, Scope, Send
from starlette.websockets import WebSocketClose

log = logging.getLogger("quartercar.server")

FRONTEND_DIR = Path(__file__).resolve().parent.parent / "frontend"
UPLOT_SUBDIR = Path("node_modules") / "uplot" / "dist"
UPLOT_MISSING = "uPlot missing: run ./run once"

_STUB_MODULE = (f"// {UPLOT_MISSING} (frontend/node_modules is not installed)\n"
                "export default null;\n")
_NO_PAGE = ("<!doctype html><meta charset=utf-8><title>quartercar</title>"
            "<p>quartercar: the dashboard files (frontend/) are not installed; the API is at "
            "<a href=\"docs\">/docs</a>.</p>")


def mount_frontend(app: FastAPI, root: Path = FRONTEND_DIR) -> None:
    """Serve `root` at "/" (index.html for "/") and its uPlot build at "/vendor/uplot/"."""
    uplot = root / UPLOT_SUBDIR
    if (uplot / "uPlot.esm.js").is_file():
        app.mount("/vendor/uplot", _Static(directory=uplot), name="uplot")
    else:
        log.warning("%s: %s not found", UPLOT_MISSING, uplot)
        app.mount("/vendor/uplot", _uplot_stub(), name="uplot")
    if (root / "index.html").is_file():
        app.mount("/", _Static(directory=root, html=True), name="frontend")
    else:
        log.warning("the dashboard files are not installed: %s has no index.html", root)
        app.mount("/", Router(routes=[Route("/", _no_page)]), name="frontend")


class _Static(StaticFiles):
    """StaticFiles that closes a WebSocket to an unknown path instead of asserting on it."""

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await WebSocketClose()(scope, receive, send)
            return
        await super().__call__(scope, receive, send)


def _uplot_stub() -> Router:
    async def module(request: Request) -> Response:
        return Response(_STUB_MODULE, media_type="text/javascript",
                        headers={"Cache-Control": "no-store"})

    async def css(request: Request) -> Response:
        return Response(f"/* {UPLOT_MISSING} */\n", media_type="text/css",
                        headers={"Cache-Control": "no-store"})

    return Router(routes=[Route("/uPlot.esm.js", module), Route("/uPlot.min.css", css)])


async def _no_page(request: Request) -> Response:
    return HTMLResponse(_NO_PAGE)
