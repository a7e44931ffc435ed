"""Runs through the API, shared by the tests that start them: through a real server
(tests/live_server.py Server) or FastAPI's TestClient, both of which have get/post. Start
one, wait for a status or its end, read its CSV as columns, its link event, and what the
stream says to a client that joins during a run; `module_server`, the module-scoped real
server fixture of the live tests."""

from __future__ import annotations

import io
import json
import time
from collections.abc import Callable, Collection, Iterator
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pytest
from live_server import Server, serving

from server.runstatus import LIVE_STATUSES
from wire import qcs1 as protocol


class Api(Protocol):
    """What these helpers call: a live_server.Server or a TestClient."""

    def get(self, path: str, **kw: Any) -> Any: ...

    def post(self, path: str, **kw: Any) -> Any: ...


def start(server: Api, scenario: dict[str, Any], **body: Any) -> int:
    """POST /api/runs with the scenario (and e.g. pace); the run's id (201 expected)."""
    r = server.post("/api/runs", json={"scenario": scenario, **body})
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def wait_status(server: Api, run_id: int, wanted: Collection[str],
                timeout_s: float = 30.0) -> dict[str, Any]:
    """The run's record once its status is one of `wanted`."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        run: dict[str, Any] = server.get(f"/api/runs/{run_id}").json()
        if run["status"] in wanted:
            return run
        time.sleep(0.05)
    raise AssertionError(f"run {run_id} never reached {sorted(wanted)} within {timeout_s} s")


def wait_end(server: Api, run_id: int, timeout_s: float = 60.0) -> dict[str, Any]:
    """The run's record once it is neither queued nor running."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        run: dict[str, Any] = server.get(f"/api/runs/{run_id}").json()
        if run["status"] not in LIVE_STATUSES:
            return run
        time.sleep(0.05)
    raise AssertionError(f"run {run_id} did not end within {timeout_s} s")


def trace(server: Api, run_id: int) -> dict[str, np.ndarray]:
    """The run's CSV, column by column."""
    text = server.get(f"/api/runs/{run_id}/csv").text
    header = text.split("\n", 1)[0].split(",")
    data = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, ndmin=2)
    return {name: data[:, i] for i, name in enumerate(header)}


def link_event(run: dict[str, Any]) -> dict[str, Any]:
    """The run's one `link` event (a network rig's counters at the end)."""
    (event,) = [e for e in run["events"] if e["kind"] == "link"]
    return event


def joining_mid_run(server: Server, run_id: int,
                    timeout_s: float = 30.0) -> tuple[dict[str, Any], protocol.Frame]:
    """(the hello, the first frame of run_id) that a client connecting to /api/stream now,
    while the run is going, receives."""
    with server.stream() as ws:
        hello = json.loads(ws.recv(timeout=10))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            message = ws.recv(timeout=deadline - time.monotonic())
            if isinstance(message, bytes):
                frame = protocol.decode_frame(message)
                if frame.run_id == run_id:
                    return hello, frame
    raise AssertionError(f"no frame of run {run_id} came within {timeout_s} s")


def module_server(prefix: str) -> Callable[[pytest.TempPathFactory], Iterator[Server]]:
    """A module-scoped fixture: one real server on a fresh data folder for the module.

        server = module_server("live")
    """
    @pytest.fixture(scope="module")
    def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
        with serving(Path(tmp_path_factory.mktemp(prefix)) / "data") as s:
            yield s

    return server  # type: ignore[no-any-return]
