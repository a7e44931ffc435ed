"""server/rig.py through the API (TestClient): the cap on a run's samples and /api/health."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import Settings
from sim.presets import preset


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
