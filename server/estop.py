"""The e-stop's fast path: POST /api/estop pressed before routing, the body or any handler.

    uvicorn -> ServerErrorMiddleware, body-size limit (Starlette) -> origin guard
            -> EstopFastPath -> the other middlewares, routing, dependencies, handlers

`EstopFastPath` is a pure ASGI middleware. For an HTTP request with method POST and path
/api/estop it stamps the arrival (``time.perf_counter()``, the first thing it does), presses
the e-stop (`Rig.estop`: a counter in memory shared with the loop process, no await before
it, no thread pool, no lock held for more than a few writes) and then answers, without
reading the body and without routing, dependencies or the token check (the e-stop is
tokenless, docs/api.md). Every other request, and every WebSocket, passes through untouched.

It must sit inside the origin guard (a foreign page's press is refused: docs/safety.md) and
outside everything that may wait (Starlette's BaseHTTPMiddleware, the routes' sync
dependencies, which run in the thread pool). What it cannot bypass is the event loop
reaching the request: uvicorn parses the request head on it. The routes that used to hold
the loop and the GIL for seconds (analysis) run in worker processes (server.analysispool),
and a flooding stream client is parsed a slice at a time and cut off (server.wsprotocol,
server.ratelimit), so that wait stays short.

The answer, 200: {"status": "estopped" | "idle", "run": id | null, "latency_ms": ms | null}.
With a live run it waits at most ACK_WAIT_S for the loop to act on this press, reading the
shared memory: for the first ACK_SPIN_S without yielding the event loop (sleeping
ACK_SPIN_POLL_S at a time, which releases the GIL; a 1 kHz loop acts within about a period,
and an answer that yielded to a busy event loop would wait for its next turn, tens of ms
under load), then yielding every ACK_POLL_S. `latency_ms` is the loop's press-to-tick time,
the same figure as the run's `estop` event (from the request's arrival to the start of the
tick computed with the actuator at zero). null: the loop had not acted within ACK_WAIT_S
(the run was ending anyway, its control rate is below 50 Hz, or the loop is stalled); the
press stays in force and the loop acts on it at its next tick.
"""

from __future__ import annotations

import asyncio
import json
import time
from typing import TYPE_CHECKING, Any

from starlette.types import ASGIApp, Receive, Scope, Send

if TYPE_CHECKING:
    from server.rig import Rig

ESTOP_PATH = "/api/estop"
ACK_WAIT_S = 0.02
"""Longest wait for the loop to act on a press before answering (20 ticks at 1 kHz)."""
ACK_POLL_S = 0.001
ACK_SPIN_S = 0.003
"""How long the wait blocks the event loop at most (three ticks at 1 kHz)."""
ACK_SPIN_POLL_S = 0.0002


async def press(rig: Rig, arrived: float) -> dict[str, Any]:
    """Press the e-stop at once (stamped `arrived`, on time.perf_counter()), then the answer:
    its status, the live run, and the loop's press-to-tick latency if it came within
    ACK_WAIT_S."""
    number, run = rig.estop(arrived)
    pressed = time.perf_counter()
    answer: dict[str, Any] = {"status": "estopped" if run is not None else "idle",
                              "run": run, "latency_ms": None}
    if run is None:
        return answer
    while True:
        acted_on, latency_ms = rig.worker.estop_ack()
        if acted_on >= number:
            answer["latency_ms"] = latency_ms
            return answer
        waited = time.perf_counter() - pressed
        if waited >= ACK_WAIT_S:
            return answer
        if waited < ACK_SPIN_S:
            time.sleep(ACK_SPIN_POLL_S)
        else:
            await asyncio.sleep(ACK_POLL_S)


class EstopFastPath:
    """Answers POST /api/estop itself, pressing before anything else runs; passes the rest."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        arrived = time.perf_counter()
        if scope["type"] != "http" or scope["path"] != ESTOP_PATH or scope["method"] != "POST":
            await self.app(scope, receive, send)
            return
        rig: Rig | None = getattr(scope["app"].state, "rig", None)
        if rig is None:  # no lifespan (the rig is not up): the route says what it can
            await self.app(scope, receive, send)
            return
        body = json.dumps(await press(rig, arrived)).encode()
        await send({"type": "http.response.start", "status": 200,
                    "headers": [(b"content-type", b"application/json"),
                                (b"content-length", str(len(body)).encode()),
                                (b"cache-control", b"no-store")]})
        await send({"type": "http.response.body", "body": body})
