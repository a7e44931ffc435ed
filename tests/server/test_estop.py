"""The e-stop's fast path (server.estop) with the real app, loop process and store: answered
before routing, the body and the token; the press stamped at the request's arrival; the
answer's latency the loop's own; an outer header guard composes with it."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from starlette.middleware.base import BaseHTTPMiddleware
from waiting import wait_until

from server.app import create_app
from server.estop import EstopFastPath
from server.rig import Rig
from server.settings import Settings

pytestmark = pytest.mark.slow
LONG = {"scenario": {"name": "long", "duration_s": 30.0,
                     "road": {"kind": "sine", "amplitude_m": 0.002, "frequency_hz": 2.0}}}
TOKEN = "a-token-of-sixteen-chars"


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    settings = Settings(data=tmp_path_factory.mktemp("data"), token=TOKEN)
    with TestClient(create_app(settings)) as c:
        yield c


def auth() -> dict[str, str]:
    return {"Authorization": f"Bearer {TOKEN}"}


def start_running(client: TestClient) -> int:
    run_id = int(client.post("/api/runs", json=LONG, headers=auth()).json()["id"])
    wait_until(lambda: status(client, run_id) == "running", "the run starts", 20)
    return run_id


def status(client: TestClient, run_id: int) -> str:
    return str(client.get(f"/api/runs/{run_id}", headers=auth()).json()["status"])


def ended(client: TestClient, run_id: int) -> dict[str, Any]:
    wait_until(lambda: status(client, run_id) not in ("queued", "running"), "the run ends", 20)
    run: dict[str, Any] = client.get(f"/api/runs/{run_id}", headers=auth()).json()
    return run


def test_with_nothing_running_the_answer_is_idle(client: TestClient) -> None:
    r = client.post("/api/estop")
    assert r.status_code == 200
    assert r.json() == {"status": "idle", "run": None, "latency_ms": None}


def test_a_press_without_token_or_json_ends_the_run_with_the_loops_latency(
        client: TestClient) -> None:
    run_id = start_running(client)
    # no token, a body that is not JSON: the fast path reads neither
    r = client.post("/api/estop", content=b"\x00 not json", headers={"content-type": "text/plain"})
    assert r.status_code == 200
    answer = r.json()
    assert answer["status"] == "estopped" and answer["run"] == run_id
    run = ended(client, run_id)
    assert run["status"] == "estopped"
    (event,) = [e for e in run["events"] if e["kind"] == "estop"]
    assert event["latency_ms"] >= 0.0
    if answer["latency_ms"] is not None:  # null only if the loop took over 20 ms to see it
        assert answer["latency_ms"] == event["latency_ms"]


def test_the_loop_measures_from_the_press_time_it_is_given(client: TestClient) -> None:
    run_id = start_running(client)
    rig: Rig = client.app.state.rig  # type: ignore[attr-defined]
    number, live = rig.estop(time.perf_counter() - 0.5)  # arrived half a second ago
    assert live == run_id
    run = ended(client, run_id)
    (event,) = [e for e in run["events"] if e["kind"] == "estop"]
    assert event["latency_ms"] >= 500.0  # from the arrival stamp, not from the press call
    acted_on, latency_ms = rig.worker.estop_ack()
    assert acted_on == number and latency_ms == event["latency_ms"]


def test_nothing_that_can_wait_lies_outside_the_fast_path(client: TestClient) -> None:
    stack = [m.cls for m in client.app.user_middleware]  # type: ignore[attr-defined]
    outside = stack[:stack.index(EstopFastPath)]
    assert not [m for m in outside if isinstance(m, type) and
                issubclass(m, BaseHTTPMiddleware)], outside


def test_the_origin_guard_runs_first_and_a_refused_press_presses_nothing(
        tmp_path: Path) -> None:
    app = create_app(Settings(data=tmp_path / "data"))  # the guard is outside the fast path
    with TestClient(app) as c:
        run_id = int(c.post("/api/runs", json=LONG).json()["id"])
        wait_until(lambda: status(c, run_id) == "running", "the run starts", 20)
        assert c.post("/api/estop", headers={"Origin": "http://evil.example"}).status_code == 403
        time.sleep(0.5)  # a press would have ended the run within a tick
        assert c.get(f"/api/runs/{run_id}").json()["status"] == "running"
        assert c.post("/api/estop", headers={"Origin": "http://testserver"}).json()[
            "status"] == "estopped"
        wait_until(lambda: status(c, run_id) != "running", "the run ends", 20)
        assert c.get(f"/api/runs/{run_id}").json()["status"] == "estopped"
