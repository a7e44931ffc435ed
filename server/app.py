"""The FastAPI application: its lifespan owns the rig (loop worker, store, hub, pump).

    uvicorn "server.app:create_app" --factory      or      quartercar serve

Errors: a ParameterError from sim (a user's bad value) becomes 422 with the field named,
in FastAPI's own error shape, so a client handles one format; nothing a user sends gives 500.
The rig coordinator's refusals (server.rigerrors) become 409 (a conflict with the rig's
state) or 503 (the rig cannot take it now), with the refusal's text as the detail: this is
the only place that gives them an HTTP status (docs/api.md §Errors).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import tomllib
from collections.abc import AsyncIterator
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from server.settings import Settings
from sim.errors import ParameterError
from sim.params import RigConfig
from sim.validate import SHOWN_CHARS

log = logging.getLogger("quartercar.server")
MAX_BODY_BYTES = 8 * 1024 * 1024
"""Largest request body: a samples road of 200 000 points fits (docs/safety.md §Bounded
requests)."""
SCHEMA_PAGES = ("/openapi.json", "/docs", "/docs/oauth2-redirect", "/redoc")
MAX_MESSAGE_CHARS = 1000
"""Longest 422 message; sim's own quote at most SHOWN_CHARS of a value (sim/validate.py)."""


def load_rig_config(settings: Settings) -> RigConfig:
    if settings.rig_file is None:
        return RigConfig()
    with open(settings.rig_file, "rb") as f:
        return RigConfig.from_mapping(tomllib.load(f))


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings if settings is not None else Settings()
    config = load_rig_config(settings)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        from server.analysispool import AnalysisPool
        from server.rig import Rig

        # the analysis workers start while the loop process starts
        analysis = AnalysisPool(settings.analysis_workers, settings.analysis_queue)
        warm = analysis.start()
        try:
            rig = Rig(settings, config, asyncio.get_running_loop())
        except BaseException:
            analysis.close()
            raise
        app.state.rig = rig
        app.state.analysis = analysis
        stats_task = asyncio.create_task(_stats_ticker(rig, settings.stats_interval_s))
        try:
            await asyncio.gather(*(asyncio.wrap_future(f) for f in warm))
            yield
        finally:
            stats_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await stats_task
            rig.close()
            analysis.close()

    app = FastAPI(title="quartercar", version=_version(), lifespan=lifespan,
                  max_body_size=MAX_BODY_BYTES,
                  description="Quarter-car active-suspension rig: runs, live stream, gains, "
                              "e-stop, analysis. Contract: docs/api.md and "
                              "docs/stream-protocol.md.")
    app.state.settings = settings
    from server import api, frontend, gainroutes, stream

    app.include_router(api.open_router)
    app.include_router(api.router)
    from server import runroutes  # the run-management routes, docs/api.md §Runs
    app.include_router(runroutes.router)
    app.include_router(stream.router)
    app.include_router(gainroutes.router)
    from server import frameroutes

    app.include_router(frameroutes.router)
    from server import presetroutes, previewroutes
    app.include_router(previewroutes.router)
    app.include_router(presetroutes.router)
    from server.spectrumroutes import router as spectrum_router
    app.include_router(spectrum_router)
    frontend.mount_frontend(app)  # after the routers: /api and the schema pages win
    app.add_exception_handler(ParameterError, _parameter_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    from server.rigerrors import RigError

    app.add_exception_handler(RigError, _rig_refused)
    from server.analysispool import AnalysisBusy, AnalysisError

    app.add_exception_handler(AnalysisBusy, _analysis_busy)
    app.add_exception_handler(AnalysisError, _analysis_failed)
    if settings.token is not None:
        app.middleware("http")(_guard_schema_pages)
    from server.analysispool import BusyAtTheDoor
    from server.estop import EstopFastPath

    # the last added is the outermost: a busy analysis pool answers 503 before routing, and
    # the e-stop's fast path comes before all else of ours; only a pure header check (the
    # origin guard) may be added after it, around it (server.estop, docs/safety.md)
    app.add_middleware(BusyAtTheDoor)
    app.add_middleware(EstopFastPath)
    from server.origin import install_guard

    install_guard(app, settings)  # the last middleware added: the outermost, it runs first
    return app


async def _guard_schema_pages(request: Request, call_next: Any) -> Any:
    """With a token, FastAPI's own pages (/openapi.json, /docs, /redoc) need it too."""
    from server.auth import COOKIE, token_ok

    if request.url.path in SCHEMA_PAGES and not token_ok(
            request.app.state.settings.token, request.headers.get("authorization"),
            request.cookies.get(COOKIE)):
        return JSONResponse(status_code=401, content={"detail": "operator token required"},
                            headers={"WWW-Authenticate": "Bearer"})
    return await call_next(request)


async def _validation_error(request: Request, exc: Exception) -> JSONResponse:
    """FastAPI's 422, without echoing the input: a NaN or a huge body must not come back
    (a NaN cannot even be written as JSON)."""
    assert isinstance(exc, RequestValidationError)
    detail = [{"loc": [_capped(p, SHOWN_CHARS) for p in err.get("loc", ())],
               "msg": _capped(str(err.get("msg", "")), MAX_MESSAGE_CHARS),
               "type": err.get("type", "value_error")} for err in exc.errors()]
    return JSONResponse(status_code=422, content={"detail": detail})


def _capped(value: Any, limit: int) -> Any:
    """A loc part or message as it goes out: a text cut to ``limit`` characters ("…" marks
    the cut), so a 422 never echoes a huge input (a key, a name); other values as they are."""
    if not isinstance(value, str) or len(value) <= limit:
        return value
    return value[:limit] + "…"


def rig_error_status(exc: Exception) -> int:
    """The HTTP status of a coordinator's refusal: 409 or 503 (server.rigerrors)."""
    from server.rigerrors import CONFLICTS, UNAVAILABLE

    if isinstance(exc, CONFLICTS):
        return 409
    if isinstance(exc, UNAVAILABLE):
        return 503
    return 500  # a RigError of a kind not mapped yet: a bug of ours, not the user's


async def _rig_refused(request: Request, exc: Exception) -> JSONResponse:
    return JSONResponse(status_code=rig_error_status(exc), content={"detail": str(exc)})


async def _analysis_busy(request: Request, exc: Exception) -> JSONResponse:
    """503 with Retry-After: every analysis worker busy and the wait queue full."""
    from server.analysispool import RETRY_AFTER_S

    return JSONResponse(status_code=503, content={"detail": str(exc)},
                        headers={"Retry-After": str(RETRY_AFTER_S)})


async def _analysis_failed(request: Request, exc: Exception) -> JSONResponse:
    return JSONResponse(status_code=500, content={"detail": f"the analysis failed: {exc}"})


async def _stats_ticker(rig: Any, interval_s: float) -> None:
    from wire import qcs1 as protocol

    while True:
        await asyncio.sleep(interval_s)
        if rig.hub.clients:
            stats = rig.stats()
            rig.hub.broadcast_stats(protocol.dumps(protocol.stats(stats["loop"], stats["clients"])))


async def _parameter_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ParameterError)
    where = "query" if request.method == "GET" else "body"
    loc = [where, *exc.field.split(".")] if exc.field else [where]
    return JSONResponse(status_code=422, content={"detail": [
        {"loc": [_capped(p, SHOWN_CHARS) for p in loc],
         "msg": _capped(str(exc), MAX_MESSAGE_CHARS), "type": "value_error"}]})


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("quartercar")
    except PackageNotFoundError:
        return "0"
