"""Runs on a real server through its API, for the network-rig tests
(tests/server/test_network_rig.py, test_rig_auth.py): start one, wait for its end, read its
CSV as columns, its link event."""

from __future__ import annotations

import io
import time
from typing import Any

import numpy as np
from live_server import Server


def start(server: Server, scenario: dict[str, Any]) -> int:
    """POST /api/runs with the scenario; the run's id (201 expected)."""
    r = server.post("/api/runs", json={"scenario": scenario})
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def wait_end(server: Server, run_id: int, timeout_s: float = 60.0) -> dict[str, Any]:
    """The run's record once it is neither queued nor running."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        run: dict[str, Any] = server.get(f"/api/runs/{run_id}").json()
        if run["status"] not in ("queued", "running"):
            return run
        time.sleep(0.05)
    raise AssertionError(f"run {run_id} did not end within {timeout_s} s")


def trace(server: Server, run_id: int) -> dict[str, np.ndarray]:
    """The run's CSV, column by column."""
    text = server.get(f"/api/runs/{run_id}/csv").text
    header = text.split("\n", 1)[0].split(",")
    data = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, ndmin=2)
    return {name: data[:, i] for i, name in enumerate(header)}


def link_event(run: dict[str, Any]) -> dict[str, Any]:
    """The run's one `link` event (a network rig's counters at the end)."""
    (event,) = [e for e in run["events"] if e["kind"] == "link"]
    return event
