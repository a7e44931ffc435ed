"""server/rig.py: a run driven through the coordinator object alone (no HTTP), and through the
API (TestClient): the cap on a run's samples, /api/health, the storage trip."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.rig import Rig
from server.rigerrors import RigBusy, RunNotLive
from server.runstatus import Pace, RunStatus
from server.settings import Settings
from sim.errors import ParameterError
from sim.params import RigConfig
from sim.presets import preset


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    """A Rig as the app's lifespan makes it, with its real loop process, on an event loop
    of its own thread (where the pump hands the stream its frames)."""
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    coordinator = Rig(Settings(data=tmp_path / "data", loop_spare=False), RigConfig(), loop)
    try:
        yield coordinator
    finally:
        coordinator.close()
        loop.call_soon_threadsafe(loop.stop)
        thread.join(timeout=10)
        loop.close()


def ended(rig: Rig, run_id: int, timeout_s: float = 60.0) -> dict[str, object]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        run = rig.get_run(run_id)
        assert run is not None
        if RunStatus(run["status"]).final:
            return run
        time.sleep(0.05)
    raise AssertionError(f"run {run_id} did not end within {timeout_s} s")


def test_a_run_start_to_end_through_the_coordinator_alone(rig: Rig) -> None:
    """No HTTP anywhere: the coordinator's own answers and refusals, its real loop."""
    with pytest.raises(ParameterError, match="give exactly one of scenario or preset"):
        rig.scenario_of(None, None)
    held = rig.scenario_of({"name": "held", "duration_s": 60.0}, None)
    first = rig.start_run(held, Pace.REALTIME)
    assert first["status"] == RunStatus.QUEUED
    run_id = int(first["id"])
    live = rig.live
    assert live is not None and (live.run_id, live.name, len(live.channels)) == (
        run_id, "held", 22)
    with pytest.raises(RigBusy, match=f"run {run_id} holds the rig; stop it first"):
        rig.start_run(rig.scenario_of(None, "bump-passive"), Pace.FAST)
    with pytest.raises(RunNotLive, match=f"run {run_id + 1} is not running"):
        rig.stop_run(run_id + 1)
    assert rig.stop_run(run_id) == {"id": run_id, "status": RunStatus.STOPPED}
    assert ended(rig, run_id)["status"] == "stopped"
    assert rig.live is None
    tiny = rig.scenario_of({"name": "tiny", "duration_s": 0.2, "road": {
        "kind": "sine", "amplitude_m": 0.001, "frequency_hz": 5.0}}, None)
    second = rig.start_run(tiny, Pace.FAST)
    run = ended(rig, int(second["id"]))
    assert (run["status"], run["n_samples"], run["pace"]) == ("finished", 201, "fast")
    assert run["scenario"] == json.loads(json.dumps(tiny.to_mapping()))  # stored as validated
    assert [e["kind"] for e in run["events"]] == ["finished"]  # type: ignore[union-attr]


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    settings = Settings(data=tmp_path_factory.mktemp("data"), max_run_samples=5000,
                        loop_spare=False)
    with TestClient(create_app(settings)) as c:
        yield c


def test_the_default_cap_is_ten_minutes_at_1_khz() -> None:
    assert Settings().max_run_samples == 600 * 1000


@pytest.mark.parametrize(("duration_s", "rate_hz", "longest"), [
    (5.001, 1000.0, "5"), (2000.0, 10000.0, "0.5"), (1.0, 10000.0, "0.5")])
def test_a_run_over_the_cap_is_422_naming_the_field_and_the_cap(
        client: TestClient, duration_s: float, rate_hz: float, longest: str) -> None:
    before = client.get("/api/runs").json()
    r = client.post("/api/runs", json={"scenario": {"duration_s": duration_s,
                                                    "control_rate_hz": rate_hz},
                                       "pace": "fast"})
    assert r.status_code == 422, r.text
    (error,) = r.json()["detail"]
    assert error["loc"] == ["body", "duration_s"]
    assert error["msg"] == (
        f"duration_s: must be <= {longest} s at control_rate_hz {rate_hz:g}: duration_s x "
        f"control_rate_hz = {duration_s * rate_hz:.0f} samples exceeds this server's "
        f"max_run_samples = 5000 (QUARTERCAR_MAX_RUN_SAMPLES), got {duration_s:g}")
    assert client.get("/api/runs").json() == before  # nothing stored


def test_a_run_at_the_cap_runs(client: TestClient) -> None:
    r = client.post("/api/runs", json={"scenario": {"duration_s": 5.0}, "pace": "fast"})
    assert r.status_code == 201, r.text
    deadline = time.monotonic() + 30
    while (run := client.get(f"/api/runs/{r.json()['id']}").json())["status"] in (
            "queued", "running"):
        assert time.monotonic() < deadline
        time.sleep(0.05)
    assert (run["status"], run["n_samples"]) == ("finished", 5001)


def test_health_is_ok_with_the_loop_pid(client: TestClient) -> None:
    health = client.get("/api/health").json()
    assert health["status"] == "ok"
    assert health["problems"] == []
    assert isinstance(health["loop_pid"], int) and health["loop_pid"] > 0
    assert (health["loop_restarts"], health["loop_spare"]) == (0, None)


def test_the_settings_refuse_a_cap_or_stall_limit_out_of_range(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="max_run_samples"):
        Settings(data=tmp_path, max_run_samples=0)
    with pytest.raises(ValueError, match="storage_stall_s"):
        Settings(data=tmp_path, storage_stall_s=0.0)


def test_a_store_that_fills_trips_the_run_and_refuses_runs_until_it_has_room(
        tmp_path: Path) -> None:
    """The storage trip without root: the database's own size cap (Store.limit_size, i.e.
    SQLite's max_page_count) fills during a realtime run."""
    settings = Settings(data=tmp_path / "data", loop_spare=False)
    with TestClient(create_app(settings)) as client:
        rig = client.app.state.rig  # type: ignore[attr-defined]
        rig.store.limit_size(rig.store.size_bytes() + 300_000)  # about 1.5 s of samples
        long = dict(preset("position-sine-1hz"), name="fills", duration_s=60.0)
        run_id = client.post("/api/runs", json={"scenario": long}).json()["id"]
        deadline = time.monotonic() + 60
        while (run := client.get(f"/api/runs/{run_id}").json())["status"] in (
                "queued", "running"):
            assert time.monotonic() < deadline, "the run never ended"
            time.sleep(0.05)
        reason = (f"storage: database or disk is full (OperationalError while storing "
                  f"samples of run {run_id})")
        assert (run["status"], run["error"]) == ("failed", f"{reason}; the run was stopped")
        health = client.get("/api/health").json()
        assert health["status"] == "degraded"
        assert [(p["part"], p["reason"]) for p in health["problems"]] == [("storage", reason)]
        refused = client.post("/api/runs", json={"scenario": {"duration_s": 0.5},
                                                 "pace": "fast"})
        assert refused.status_code == 503
        assert refused.json()["detail"].startswith(reason)
        rig.store.limit_size(1 << 30)  # room again
        deadline = time.monotonic() + 30
        while client.get("/api/health").json()["status"] != "ok":
            assert time.monotonic() < deadline, "the store never recovered"
            time.sleep(0.05)
        stored = client.get(f"/api/runs/{run_id}").json()
        assert [e["kind"] for e in stored["events"]] == ["trip", "estop", "failed"]
        estop = stored["events"][1]
        assert 0 < stored["n_samples"] <= estop["index"]
        after = client.post("/api/runs", json={"scenario": {"duration_s": 0.5}, "pace": "fast"})
        assert after.status_code == 201, after.text
