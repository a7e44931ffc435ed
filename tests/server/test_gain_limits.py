"""GET /api/runs/{run_id}/gain-limits through the real app (FastAPI's TestClient, its loop
process and analysis pool): a live force-loop run before and after a gain change, a stored
run after its run ended, a position run, a skyhook run, a passive run, unknown ids; and a
real server driving a virtual agent (a network rig): the range at the gate's delay."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from live_agent import Agent
from live_server import Server
from rig_runs import wait_end, wait_status

from server.app import create_app
from server.gainroutes import active_gains, delay_of
from server.settings import Settings
from sim.gainrange import stable_interval
from sim.params import RigConfig
from sim.pid import PidGains
from sim.presets import preset
from sim.scenario import scenario_from_mapping

RIG = RigConfig()
LONG = 30.0  # s: the live runs are stopped by the tests long before


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    data = tmp_path_factory.mktemp("data")
    with TestClient(create_app(Settings(data=data))) as c:
        yield c


def start(client: TestClient, scenario: dict[str, Any], pace: str = "realtime") -> int:
    r = client.post("/api/runs", json={"scenario": scenario, "pace": pace})
    assert r.status_code == 201, r.text
    run_id = int(r.json()["id"])
    if pace == "realtime":
        wait_status(client, run_id, {"running"})
    return run_id


def limits(client: TestClient, run_id: int) -> dict[str, Any]:
    r = client.get(f"/api/runs/{run_id}/gain-limits")
    assert r.status_code == 200, r.text
    doc: dict[str, Any] = r.json()
    return doc


def test_a_force_loop_run_before_and_after_a_gain_change(client: TestClient) -> None:
    scenario = {**preset("bump-lqr-actuator"), "duration_s": LONG}
    sc = scenario_from_mapping(scenario)
    run_id = start(client, scenario)
    try:
        doc = limits(client, run_id)
        assert doc["run"] == run_id
        assert doc["loop"] == "force_pid"
        assert (doc["rate_hz"], doc["delay_ticks"]) == (1000.0, 0)
        assert "linear model" in doc["basis"]
        assert list(doc["gains"]) == ["kp", "ki", "kd"]
        kp = doc["gains"]["kp"]
        assert (kp["active"], kp["unit"], kp["loop"]) == (0.4, "V/N", "force_pid")
        assert (doc["gains"]["ki"]["unit"], doc["gains"]["kd"]["unit"]) == ("V/(N·s)", "V·s/N")
        assert (kp["stable_min"], kp["stable_max"]) == stable_interval(sc, RIG, "force_pid",
                                                                       "kp")
        assert kp["active_stable"] is True
        before = doc["gains"]

        r = client.patch(f"/api/runs/{run_id}/gains",
                         json={"force_pid": {"kp": 0.5, "ki": 10.0, "kd": 0.0}})
        assert r.status_code == 200, r.text
        after = limits(client, run_id)["gains"]
        active = {"force_pid": PidGains(0.5, 10.0, 0.0, 100.0)}
        assert [after[k]["active"] for k in ("kp", "ki", "kd")] == [0.5, 10.0, 0.0]
        for name in ("kp", "ki", "kd"):
            expected = stable_interval(sc, RIG, "force_pid", name, active)
            assert (after[name]["stable_min"], after[name]["stable_max"]) == expected
        # ki lowered to 10 V/(N·s): kp may go higher; kp raised: ki's limit moves too
        assert after["kp"]["stable_max"] != before["kp"]["stable_max"]
        assert after["ki"]["stable_max"] != before["ki"]["stable_max"]
        assert limits(client, run_id)["gains"] == after  # the kept answer
    finally:
        client.post(f"/api/runs/{run_id}/stop")
    run = wait_end(client, run_id)
    assert run["status"] == "stopped"
    # the stored run: its gain_change event gives the active values
    stored = limits(client, run_id)["gains"]
    assert [stored[k]["active"] for k in ("kp", "ki", "kd")] == [0.5, 10.0, 0.0]
    assert stored["kp"]["stable_max"] == after["kp"]["stable_max"]


def test_a_position_run_ranges_its_position_loop(client: TestClient) -> None:
    scenario = {**preset("position-step"), "duration_s": LONG}
    run_id = start(client, scenario)
    try:
        doc = limits(client, run_id)
    finally:
        client.post(f"/api/runs/{run_id}/stop")
    wait_end(client, run_id)
    assert doc["loop"] == "position_pid"
    gains = doc["gains"]
    assert [gains[k]["unit"] for k in ("kp", "ki", "kd")] == ["V/m", "V/(m·s)", "V·s/m"]
    pid = scenario_from_mapping(scenario).controller.gains
    assert [gains[k]["active"] for k in ("kp", "ki", "kd")] == [pid.kp, pid.ki, pid.kd]
    hi = stable_interval(scenario_from_mapping(scenario), RIG, "position_pid", "kd")
    assert (gains["kd"]["stable_min"], gains["kd"]["stable_max"]) == hi


def test_a_skyhook_run_ranges_c_sky(client: TestClient) -> None:
    scenario = {"name": "sky", "road": {"kind": "sine", "amplitude_m": 0.001,
                                        "frequency_hz": 2.0},
                "controller": {"kind": "skyhook", "c_sky_Nspm": 500.0}, "duration_s": 1.0}
    run_id = start(client, scenario, pace="fast")
    wait_end(client, run_id)
    doc = limits(client, run_id)
    assert doc["loop"] == "skyhook"
    sky = doc["gains"]["c_sky_Nspm"]
    assert (sky["active"], sky["unit"], sky["loop"], sky["stable_min"]) == (
        500.0, "N·s/m", "skyhook", 0.0)
    ms = RIG.mechanics.sprung_mass_kg
    assert sky["stable_max"] == pytest.approx(2.0 * ms * 1000.0, rel=0.01)  # 2·ms/T


def test_a_passive_run_has_no_gains(client: TestClient) -> None:
    run_id = start(client, preset("bump-passive"), pace="fast")
    wait_end(client, run_id)
    assert limits(client, run_id) == {"run": run_id, "loop": None, "gains": {},
                                      "rate_hz": 1000.0, "delay_ticks": 0,
                                      "basis": limits(client, run_id)["basis"]}


def test_unknown_runs_are_404_and_a_bad_id_422(client: TestClient) -> None:
    for run_id in (999999, 0, -1, 2**40):
        r = client.get(f"/api/runs/{run_id}/gain-limits")
        assert r.status_code == 404, (run_id, r.text)
        assert r.json() == {"detail": f"run {run_id} not found"}
    r = client.get("/api/runs/abc/gain-limits")
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"] == ["path", "run_id"]


def test_the_active_gains_are_the_last_event_of_each_loop() -> None:
    run = {"events": [
        {"kind": "gain_change", "index": 5, "loop": "force_pid",
         "gains": {"kp": 0.5, "ki": 40.0, "kd": 0.0, "derivative_filter_hz": 100.0}},
        {"kind": "gain_change", "index": 9, "loop": "lqr", "gains": {"K": [1, 2, 3, 4]}},
        {"kind": "gain_change", "index": 12, "loop": "force_pid",
         "gains": {"kp": 0.6, "ki": 30.0, "kd": 0.001, "derivative_filter_hz": 80.0}},
        {"kind": "stopped", "index": 20, "error": None}]}
    assert active_gains(run) == {"force_pid": PidGains(0.6, 30.0, 0.001, 80.0),
                                 "lqr_K": [1.0, 2.0, 3.0, 4.0]}
    sky = {"events": [{"kind": "gain_change", "index": 3, "loop": "skyhook",
                       "gains": {"c_sky_Nspm": 900.0}}]}
    assert active_gains(sky) == {"skyhook_c_sky_Nspm": 900.0}
    assert active_gains({"events": []}) == {}


def test_the_delay_is_the_gates() -> None:
    """The simulator 0; a network rig at least 1, the live run's measured delay, a stored
    run's link event; capped at the model's longest."""
    assert delay_of(0, None, {"events": []}) == 0
    assert delay_of(1, None, {"events": []}) == 1
    assert delay_of(1, 3, {"events": []}) == 3
    link = {"events": [{"kind": "link", "index": 100, "delay_ticks": 4}]}
    assert delay_of(1, None, link) == 4
    assert delay_of(1, 7, link) == 7
    assert delay_of(1, 10**6, {"events": []}) == 200


@pytest.mark.slow
def test_on_a_network_rig_the_range_is_at_the_gates_delay(tmp_path: Path) -> None:
    agent = Agent()
    agent.start()
    server = Server(tmp_path / "data", rig=agent.url, rig_key=agent.key_file)
    try:
        server.start()
        scenario = {**preset("bump-lqr-actuator"), "duration_s": LONG}
        r = server.post("/api/runs", json={"scenario": scenario})
        assert r.status_code == 201, r.text
        run_id = int(r.json()["id"])
        try:
            wait_status(server, run_id, {"running"})
            r = server.get(f"/api/runs/{run_id}/gain-limits")
            assert r.status_code == 200, r.text
            doc = r.json()
            record = server.get(f"/api/runs/{run_id}").json()
        finally:
            server.post(f"/api/runs/{run_id}/stop")
        delay = doc["delay_ticks"]
        assert delay >= 1  # at least one period late, as the gate judges a live change
        sc = scenario_from_mapping(record["scenario"])
        kp = doc["gains"]["kp"]
        assert (kp["stable_min"], kp["stable_max"]) == stable_interval(
            sc, RIG, "force_pid", "kp", delay_ticks=delay)
        on_the_simulator = stable_interval(sc, RIG, "force_pid", "kp")
        assert on_the_simulator is not None and on_the_simulator[1] is not None
        assert kp["stable_max"] < on_the_simulator[1]  # the delay costs margin
    finally:
        server.stop()
        agent.stop()
