"""The analysis pool: the CPU-heavy routes' work in worker processes, with bounded admission.

    GET /api/bode, /api/lqr, /api/modes --AnalysisPool.run(job, …)--> a worker process
                                        <--------- JSON bytes ---------

A job (server.analysis: bode_json, lqr_json, modes_json) computes its document and encodes it
as JSON in the worker, so neither the numbers nor a large answer's json.dumps ever runs in
the web process: its event loop and GIL stay free for the e-stop (server.estop) and the
stream. The workers are a ``concurrent.futures.ProcessPoolExecutor`` (spawn context; Linux's
default fork would copy a web process with threads) of `workers` processes, created in the
app's lifespan and started at once (warm: imports done, a tiny design computed). They run
at nice ANALYSIS_NICE and ignore SIGINT (Ctrl-C is the web process's to handle), so that on
a busy machine the web process and the loop come first.

Admission: at most `workers + queue` jobs are in the pool at any time (running or waiting for
a worker). A job beyond that is refused at once with `AnalysisBusy` (the routes answer 503
with Retry-After: RETRY_AFTER_S), so a burst of requests cannot build an unbounded backlog
or an unbounded wait. A job counts until its worker is done with it, also when its client
has gone. If a worker process dies (BrokenProcessPool), the pool is replaced by a new one and
the request that saw it gets AnalysisBusy; the next one works.

A job's ParameterError (e.g. f_max not above f_min) comes back as the same ParameterError
(422 naming the field); any other failure as AnalysisError.

`BusyAtTheDoor` is a pure ASGI middleware that answers that 503 before routing while the
pool is full, for a request to an analysis route that carries the token (when one is set),
after holding it BUSY_DELAY_S. Measured with 45 clients looping GET /api/bode?points=20000
on the shared development VM (bench/estop_benchmark.py, docs/safety.md): with the 503
answered at once (by the route, or here without the hold) they made up to 1700 requests a
second and the e-stop's request waited 40-400 ms for the event loop to reach it; held, they
make about 90 a second and most presses are answered within 10 ms.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from starlette.requests import HTTPConnection
from starlette.types import ASGIApp, Receive, Scope, Send

from sim.errors import ParameterError

ANALYSIS_NICE = 10
"""Niceness added to each worker process (lower CPU priority than the web process)."""
PARENT_CHECK_S = 0.5
"""How often a worker checks that the web process that made it is still there [s]."""
RETRY_AFTER_S = 1
"""The Retry-After of a 503 "analysis busy", in whole seconds."""
BUSY_DELAY_S = 0.5
"""How long BusyAtTheDoor holds its 503 before sending it: a client that retries at once,
ignoring Retry-After, then costs the event loop two requests a second per connection, not
thousands (a sleeping task costs nothing)."""

Job = Callable[..., bytes]
ANALYSIS_PATHS = frozenset({"/api/bode", "/api/lqr", "/api/modes"})


class AnalysisBusy(RuntimeError):  # noqa: N818 (the name the routes use)
    """Every analysis worker is busy and the wait queue is full (or a worker just died)."""


class AnalysisError(RuntimeError):
    """A job failed in its worker for another reason than a bad parameter."""


def _init_worker(parent_pid: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with contextlib.suppress(OSError):
        os.nice(ANALYSIS_NICE)
    threading.Thread(target=_exit_with_parent, args=(parent_pid,), name="parent-watch",
                     daemon=True).start()


def _exit_with_parent(parent_pid: int) -> None:
    """End this worker once the web process that made it is gone (SIGKILL, a crash): checked
    every PARENT_CHECK_S, so a crashed server never leaves its analysis workers behind."""
    while os.getppid() == parent_pid:
        time.sleep(PARENT_CHECK_S)
    os._exit(0)


def _call(job: Job, args: tuple[Any, ...]) -> tuple[str, Any]:
    """Run a job in the worker: ("ok", bytes), ("parameter", (field, detail)) or ("error",
    text). A ParameterError does not survive pickling (its __init__ takes two arguments), so
    it travels as its parts."""
    try:
        return "ok", job(*args)
    except ParameterError as exc:
        return "parameter", (exc.field, exc.detail)
    except Exception as exc:
        return "error", f"{type(exc).__name__}: {exc}"


def _warm() -> tuple[str, Any]:
    """Import and run every job once on a tiny input, so the first request is not slow."""
    from server import analysis, spectrumjobs
    from sim.lqr import LqrWeights
    from sim.params import RigConfig

    rig, weights = RigConfig(), LqrWeights.named("ride-moderate")
    analysis.modes_json(rig)
    analysis.lqr_json(rig, weights)
    analysis.bode_json(rig, weights, 1.0, 10.0, 3)
    spectrumjobs.warm()
    return "ok", b""


class AnalysisPool:
    """`workers` processes and room for `queue` waiting jobs; thread-safe."""

    def __init__(self, workers: int, queue: int) -> None:
        if workers < 1 or queue < 0:
            raise ValueError(f"workers must be >= 1 and queue >= 0, got {workers}, {queue}")
        self.workers = workers
        self.capacity = workers + queue
        self._lock = threading.Lock()
        self._in_flight = 0
        self._closed = False
        self._executor = self._new_executor()

    def _new_executor(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=self.workers, initializer=_init_worker,
                                   initargs=(os.getpid(),),
                                   mp_context=multiprocessing.get_context("spawn"))

    @property
    def in_flight(self) -> int:
        """Jobs admitted and not yet done (running or waiting for a worker)."""
        return self._in_flight

    def start(self) -> list[Future[tuple[str, Any]]]:
        """Start every worker (one warm-up job each); the warm-up futures, to wait on."""
        return [self._executor.submit(_warm) for _ in range(self.workers)]

    @property
    def full(self) -> bool:
        """No room for one more job now."""
        return self._closed or self._in_flight >= self.capacity

    def busy_text(self) -> str:
        return (f"analysis busy: {self.workers} worker(s) busy and "
                f"{self.capacity - self.workers} request(s) waiting; retry in "
                f"{RETRY_AFTER_S} s")

    def admit(self) -> None:
        """Count one more job in the pool, or AnalysisBusy if it is full."""
        with self._lock:
            if self._closed:
                raise AnalysisBusy("the analysis pool is closed (the server is stopping)")
            if self._in_flight >= self.capacity:
                raise AnalysisBusy(self.busy_text())
            self._in_flight += 1

    def _release(self, _: object = None) -> None:
        with self._lock:
            self._in_flight -= 1

    def submit(self, job: Job, *args: Any) -> Future[tuple[str, Any]]:
        """Admit (AnalysisBusy if full) and hand the job to a worker; its future of `_call`'s
        answer. The job counts until the future is done."""
        return self._submit(job, args)[0]

    def _submit(self, job: Job, args: tuple[Any, ...]
                ) -> tuple[Future[tuple[str, Any]], ProcessPoolExecutor]:
        self.admit()
        executor = self._executor
        try:
            future = executor.submit(_call, job, args)
        except BrokenProcessPool:
            self._release()
            self._replace(executor)
            raise AnalysisBusy("an analysis worker died and was replaced; retry") from None
        except BaseException:
            self._release()
            raise
        future.add_done_callback(self._release)
        return future, executor

    async def run(self, job: Job, *args: Any) -> bytes:
        """The job's bytes, computed in a worker; AnalysisBusy when the pool is full,
        ParameterError as the job raised it, AnalysisError for any other failure."""
        future, executor = self._submit(job, args)
        try:
            status, value = await asyncio.wrap_future(future)
        except BrokenProcessPool:
            self._replace(executor)
            raise AnalysisBusy("an analysis worker died and was replaced; retry") from None
        if status == "ok":
            data: bytes = value
            return data
        if status == "parameter":
            raise ParameterError(*value)
        raise AnalysisError(value)

    def _replace(self, broken: ProcessPoolExecutor) -> None:
        """A new executor in place of `broken` (once, however many requests saw it break)."""
        with self._lock:
            if self._closed or self._executor is not broken:
                return
            self._executor = self._new_executor()
        broken.shutdown(wait=False, cancel_futures=True)

    def close(self) -> None:
        """Refuse new jobs, drop waiting ones, let running ones end, stop the workers."""
        with self._lock:
            self._closed = True
        self._executor.shutdown(wait=True, cancel_futures=True)


class BusyAtTheDoor:
    """503 "analysis busy" for an analysis route while the pool is full, before routing."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope["path"] in ANALYSIS_PATHS:
            pool: AnalysisPool | None = getattr(scope["app"].state, "analysis", None)
            if pool is not None and pool.full and _token_ok(scope):
                await asyncio.sleep(BUSY_DELAY_S)
                body = json.dumps({"detail": pool.busy_text()}).encode()
                await send({"type": "http.response.start", "status": 503,
                            "headers": [(b"content-type", b"application/json"),
                                        (b"content-length", str(len(body)).encode()),
                                        (b"retry-after", str(RETRY_AFTER_S).encode())]})
                await send({"type": "http.response.body", "body": body})
                return
        await self.app(scope, receive, send)


def _token_ok(scope: Scope) -> bool:
    """The request carries the operator token, or none is set (else the route's 401)."""
    from server.auth import COOKIE, token_ok

    expected = scope["app"].state.settings.token
    if expected is None:
        return True
    connection = HTTPConnection(scope)
    return token_ok(expected, connection.headers.get("authorization"),
                    connection.cookies.get(COOKIE))
