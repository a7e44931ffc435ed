"""The hardware loop with real processes on loopback: `quartercar serve --rig udp://` driving a
`quartercar agent --virtual` (docs/rig-protocol.md, docs/safety.md §Link quality, §Watchdogs
and limits of the rig).

Each test starts its own agent and server (a kill leaves nothing to share); a run is the
thesis's bump with LQR through the voice coil, on the estimated state.
"""

from __future__ import annotations

import re
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from live_agent import Agent
from live_server import Server
from rig_runs import link_event, start, trace, wait_end

from sim.presets import preset
from sim.rigloop import RIG_COLUMNS
from sim.scenario import scenario_from_mapping
from sim.simulator import simulate

pytestmark = pytest.mark.slow


def bump(duration_s: float = 3.0) -> dict[str, Any]:
    scenario = preset("bump-lqr-actuator")
    scenario["duration_s"] = duration_s
    return scenario


@pytest.fixture
def agent(request: pytest.FixtureRequest) -> Iterator[Agent]:
    marker = request.node.get_closest_marker("agent_options")
    a = Agent(*(marker.args if marker else ()))
    a.start()
    try:
        yield a
    finally:
        a.stop()


@pytest.fixture
def server(tmp_path: Path, agent: Agent) -> Iterator[Server]:
    s = Server(tmp_path / "data", rig=agent.url, rig_key=agent.key_file)
    s.start()
    try:
        yield s
    finally:
        s.stop()






def wait_samples(server: Server, run_id: int, n: int, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        run = server.get(f"/api/runs/{run_id}").json()
        assert run["status"] in ("queued", "running"), run
        if run["n_samples"] >= n:
            return
        time.sleep(0.05)
    raise AssertionError(f"run {run_id} did not reach {n} samples")






BUMP_WINDOW = (0.45, 0.75)
"""The bump (0.5-0.515 s) and the strong part of the response after it [s]."""


TRIES = 6


def undisturbed_bump(server: Server, scenario: dict[str, Any], reference: np.ndarray
                     ) -> tuple[float, dict[str, np.ndarray], dict[str, Any]]:
    """(max |zsusp − reference| / peak, trace, run) of the first of up to TRIES runs within 5 %
    of peak; every run must record every tick.

    The error is taken over the ticks with a fresh sample (a stale tick records the held
    measurement of the tick before). Disturbed: a tick without a fresh sample during the
    bump. On a loaded machine an answer is sometimes a few ms late (round trip max 1-9 ms);
    a stale tick while the wheel hits the bump changes what the controller does and moved
    zsusp by up to 15 % of peak. Such a run is real behaviour of a late rig, not an error of
    the loop: a disturbed run beyond 5 % is run again, an undisturbed one beyond 5 % fails at
    once, and so do TRIES disturbed ones.
    """
    ticks = round(scenario["duration_s"] * 1000) + 1
    peak = float(np.max(np.abs(reference)))
    seen = []
    for _ in range(TRIES):
        run = wait_end(server, start(server, scenario))
        assert run["status"] == "finished", run
        got = trace(server, run["id"])
        assert tuple(got) == RIG_COLUMNS
        assert run["n_samples"] == ticks and len(got["t"]) == ticks  # every tick has its row
        np.testing.assert_allclose(got["t"], np.arange(ticks) / 1000.0, atol=1e-12)
        link = link_event(run)
        assert link["commands_sent"] >= ticks and link["garbage"] == 0
        assert got["stale"].sum() == link["stale_ticks"]
        fresh = got["stale"] == 0  # a stale tick records the previous tick's measurement
        error = float(np.max(np.abs(got["zsusp"] - reference)[fresh]) / peak)
        in_bump = (got["t"] >= BUMP_WINDOW[0]) & (got["t"] < BUMP_WINDOW[1])
        disturbed = int(got["stale"][in_bump].sum())
        seen.append(f"{error:.1%} of peak, {disturbed} stale ticks in the bump")
        if error < 0.05:  # within the bound, disturbed or not
            return error, got, run
        assert disturbed, f"zsusp differs by {seen[-1]} (runs: {seen})"
        time.sleep(3.0)  # the rig comes to rest before the next run
    raise AssertionError(f"the machine disturbed all {TRIES} runs: {seen}")


def test_a_bump_through_the_network_rig_matches_the_in_process_test(
        server: Server, agent: Agent) -> None:
    """Every tick recorded; an undisturbed run within 5 % of the in-process run (the same
    test on the estimated state: a rig measures no velocities)."""
    scenario = bump()
    offline, _ = simulate(scenario_from_mapping(
        {**scenario, "controller": {**scenario["controller"], "state": "estimated"}}))
    reference = offline.column("zsusp")
    _, got, _ = undisturbed_bump(server, scenario, reference)
    # what the CSV shows comes from the measurements; the virtual rig's truth is beside them
    peak = np.max(np.abs(reference))
    assert np.array_equal(got["zsusp"], got["zsusp_meas"])
    assert np.max(np.abs(got["zsusp_true"] - got["zsusp"])) < 0.02 * peak
    assert np.all(np.isnan(got["i_coil"])) and np.all(np.isfinite(got["i_coil_true"]))
    stats = server.get("/api/stats").json()["loop"]
    assert stats["link"]["commands_sent"] >= 3001


def test_the_passive_bump_through_the_network_rig_matches_the_in_process_test(
        server: Server, agent: Agent) -> None:
    """No estimator in the loop: the coil in circuit at 0 V on both sides (a rig always has
    its coil), so the comparison is with the very same in-process scenario."""
    scenario = preset("bump-passive")
    scenario["actuator"] = {"kind": "voice_coil"}
    offline, _ = simulate(scenario_from_mapping(scenario))
    _, got, _ = undisturbed_bump(server, scenario, offline.column("zsusp"))
    assert np.all(got["duty"] == 0.0)


def test_the_agent_killed_fails_the_run_by_the_server_watchdog(server: Server,
                                                                agent: Agent) -> None:
    run_id = start(server, bump(20.0))
    wait_samples(server, run_id, 500)
    killed = agent.kill()
    while (status := server.get(f"/api/runs/{run_id}").json()["status"]) == "running":
        assert time.monotonic() - killed < 10.0, "the run went on after the agent was killed"
        time.sleep(0.005)
    run = server.get(f"/api/runs/{run_id}").json()
    # how soon is a benchmark figure (the loop's own words: "no sample … for 51 ms")
    assert status == "failed" and "rig watchdog" in run["error"], run
    trips = [e for e in run["events"] if e["kind"] == "trip"]
    assert trips and trips[0]["limit"] == "rig_watchdog"

    # the server carries on: an agent on the same port again, and a new run goes
    again = Agent(*agent.options, key_file=agent.key_file)
    again.port, again.url = agent.port, agent.url
    again.start()
    try:
        assert wait_end(server, start(server, bump(0.5)))["status"] == "finished"
    finally:
        again.stop()


def test_the_server_killed_trips_the_agents_watchdog(
        server: Server, agent: Agent) -> None:
    run_id = start(server, bump(20.0))
    wait_samples(server, run_id, 500)
    server.kill_all()
    _, line = agent.wait_for("watchdog_trip", 10.0)
    assert line["duty"] == 0 and line["since_ms"] >= 50.0


@pytest.mark.agent_options("--stall-after", "1.0", "--stall-ms", "100")
def test_an_agent_stalled_for_100_ms_trips_the_run(server: Server, agent: Agent) -> None:
    run = wait_end(server, start(server, bump(5.0)))
    assert run["status"] == "failed" and "rig watchdog" in run["error"], run
    assert 800 < run["n_samples"] < 3000
    agent.wait_for("stall", 2.0)


@pytest.mark.agent_options("--drop", "0.05", "--seed", "7")
def test_five_percent_loss_completes_with_the_losses_counted(
        server: Server, agent: Agent) -> None:
    run = wait_end(server, start(server, bump()))
    assert run["status"] == "finished", run
    got = trace(server, run["id"])
    assert run["n_samples"] == 3001 and len(got["t"]) == 3001  # no tick is missing
    link = link_event(run)
    # each way loses 5 %: about 10 % of the round trips, each a tick without fresh data
    assert 0.04 * 3001 < link["lost"] < 0.2 * 3001, link
    assert link["stale_ticks"] == got["stale"].sum() > 0.04 * 3001
    assert set(np.unique(got["stale"])) == {0.0, 1.0}
    stats = server.get("/api/stats").json()["loop"]
    assert stats["link"]["lost"] == link["lost"]


def test_garbage_at_the_agent_is_counted_and_the_run_goes_on(
        server: Server, agent: Agent) -> None:
    run_id = start(server, bump(2.0))
    wait_samples(server, run_id, 200)
    rng = np.random.default_rng(5)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as spray:
        for i in range(200):
            size = int(rng.integers(0, 80))
            data = rng.bytes(size) if i % 2 else b"QCR2\x02\x01" + rng.bytes(size)
            spray.sendto(data, ("127.0.0.1", agent.port))
            time.sleep(0.002)
    run = wait_end(server, run_id)
    assert run["status"] == "finished", run
    agent.stop()
    (stopped,) = [line for _, line in _drain(agent) if line["state"] == "stopped"]
    assert stopped["counters"]["garbage"] >= 200


def _drain(agent: Agent) -> list[tuple[float, dict[str, Any]]]:
    out = list(agent.seen)
    while not agent.lines.empty():
        out.append(agent.lines.get())
    return out


def test_estop_reaches_the_agent(server: Server, agent: Agent) -> None:
    run_id = start(server, bump(10.0))
    wait_samples(server, run_id, 300)
    assert server.post("/api/estop").status_code == 200
    agent.wait_for("estop", 10.0)  # how soon: bench/estop_benchmark.py
    assert wait_end(server, run_id)["status"] == "estopped"


def test_a_rig_test_needs_the_voice_coil_and_an_answering_agent(
        server: Server, agent: Agent, tmp_path: Path) -> None:
    ideal = preset("bump-lqr")
    r = server.post("/api/runs", json={"scenario": ideal})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-2:] == ["actuator", "kind"]
    shaky = bump(1.0)
    shaky["actuator"]["force_pid"]["kp"] = 1.2  # stable without the rig's delay, not with it
    r = server.post("/api/runs", json={"scenario": shaky})
    assert r.status_code == 409 and "one period late" in r.json()["detail"], r.text
    agent.stop()
    r = server.post("/api/runs", json={"scenario": bump(1.0)})
    assert r.status_code == 503 and "does not answer" in r.json()["detail"], r.text
    runs = server.get("/api/runs").json()
    assert runs[0]["status"] == "failed"


def test_live_gains_tune_the_network_rig(server: Server, agent: Agent) -> None:
    # long enough for every request on a loaded machine (each gates the gains: seconds
    # there); the test stops it
    run_id = start(server, bump(60.0))
    wait_samples(server, run_id, 300)
    ok = server.patch(f"/api/runs/{run_id}/gains",
                      {"force_pid": {"kp": 0.5, "ki": 40.0, "kd": 0.0}})
    assert ok.status_code == 200, ok.text
    lqr = server.patch(f"/api/runs/{run_id}/gains", {"lqr": {"weights": "ride-heavy"}})
    assert lqr.status_code == 200, lqr.text
    refused = server.patch(f"/api/runs/{run_id}/gains",
                           {"force_pid": {"kp": 5000.0, "ki": 40.0, "kd": 0.0}})
    assert refused.status_code == 409 and "unstable" in refused.json()["detail"]
    # stable in simulation (up to 1.70 V/N) but not with the rig's period of delay (0.94 V/N;
    # the measured delay: one period on loopback, more if the machine is slow to answer)
    late = server.patch(f"/api/runs/{run_id}/gains",
                        {"force_pid": {"kp": 1.2, "ki": 40.0, "kd": 0.0}})
    assert late.status_code == 409, late.text
    assert re.search(r"the actuator (one period|\d+ periods) late", late.json()["detail"]), \
        late.text
    server.post(f"/api/runs/{run_id}/stop")
    run = wait_end(server, run_id)
    assert run["status"] == "stopped"
    changes = [e for e in run["events"] if e["kind"] == "gain_change"]
    assert [e["index"] for e in changes] == [ok.json()["index"], lqr.json()["index"]]
    got = trace(server, run_id)
    assert len(got["t"]) == run["n_samples"]  # and the trace goes on through both changes


# -- link quality: the gate with the measured delay, the link's trips (docs/safety.md) --------


@pytest.mark.agent_options("--delay-ms", "30")
def test_a_30_ms_link_is_refused_by_the_gate_for_the_preset_gains(
        server: Server, agent: Agent) -> None:
    """Round trip ~32 ms: the actuator 33 periods late, where the preset LQR through the coil
    is unstable (stable up to 6 periods): 409 with the gate's reason, the run stored failed,
    nothing driven."""
    r = server.post("/api/runs", json={"scenario": bump()})
    assert r.status_code == 409, r.text
    detail = r.json()["detail"]
    assert "the gate refuses this test with the measured link delay" in detail, detail
    found = re.search(r"round trip is ([0-9.]+) ms .* acts ([0-9]+) periods late, and its "
                      r"gains are stable only up to 6 ", detail)
    assert found is not None, detail
    rtt_ms, late = float(found.group(1)), int(found.group(2))
    assert 30.0 <= rtt_ms < 300.0 and late == int(rtt_ms) + 1, detail
    assert "closed loop unstable" in detail
    (listed, *_) = server.get("/api/runs").json()
    run = server.get(f"/api/runs/{listed['id']}").json()
    assert run["status"] == "failed" and run["error"] == detail
    assert run["n_samples"] == 0
    # a passive test has no gains to destabilise: the rig file's link.max_rtt_ms refuses it
    passive = preset("bump-passive")
    passive["actuator"] = {"kind": "voice_coil"}
    r = server.post("/api/runs", json={"scenario": passive})
    assert r.status_code == 409 and "beyond link.max_rtt_ms = 20" in r.json()["detail"], r.text


@pytest.mark.agent_options("--drop", "0.2", "--seed", "11")
def test_twenty_percent_loss_trips_the_run_with_a_loss_reason(
        server: Server, agent: Agent) -> None:
    """20 % each way: about 36 % of the commands get no answer; the run fails with a
    link_loss trip once half the window (0.5 s) has passed, the agent is sent an e-stop."""
    run = wait_end(server, start(server, bump(10.0)))
    assert run["status"] == "failed", run
    assert run["error"].startswith("link loss ") and "exceeds link.max_loss_fraction = 20 %" \
        in run["error"], run["error"]
    (trip,) = [e for e in run["events"] if e["kind"] == "trip"]
    assert trip["limit"] == "link_loss" and 0.2 < trip["value"] < 0.6, trip
    assert trip["reason"] == run["error"]
    assert 400 < run["n_samples"] < 10001  # no trip before half the window; long before the end
    link = link_event(run)
    assert link["trip"] == run["error"]
    assert link["max_loss_fraction"] == 0.2 and link["window_s"] == 1.0
    assert link["window_loss"] > 0.2
    agent.wait_for("estop", 5.0)  # the agent was told: driver off


@pytest.mark.agent_options("--delay-ms", "2")
def test_live_gains_are_gated_with_the_measured_delay(server: Server, agent: Agent) -> None:
    """Round trip ~2.3 ms: 3 periods of delay (the preset gains are stable up to 6). A force
    kp of 0.7 V/N is stable one period late but not two: refused with the measured delay;
    softer gains raise the delay margin the loop reports."""
    run_id = start(server, bump(60.0))  # the test stops it
    wait_samples(server, run_id, 300)
    link = server.get("/api/stats").json()["loop"]["link"]
    assert link["delay_ticks"] >= 3 and link["delay_margin_ticks"] == 6, link
    assert link["start_rtt_ms"] >= 2.0 and link["delay_limit_ms"] == pytest.approx(6.0)
    late = server.patch(f"/api/runs/{run_id}/gains",
                        {"force_pid": {"kp": 0.7, "ki": 40.0, "kd": 0.0}})
    assert late.status_code == 409 and "periods late" in late.json()["detail"], late.text
    soft = server.patch(f"/api/runs/{run_id}/gains",
                        {"force_pid": {"kp": 0.2, "ki": 10.0, "kd": 0.0}})
    assert soft.status_code == 200, soft.text
    deadline = time.monotonic() + 10.0
    while (margin := server.get("/api/stats").json()["loop"]["link"]["delay_margin_ticks"]) \
            == 6:
        assert time.monotonic() < deadline, "the loop did not report the new margin"
        time.sleep(0.05)
    assert margin > 6
    server.post(f"/api/runs/{run_id}/stop")
    assert wait_end(server, run_id)["status"] == "stopped"
