"""Against a real `quartercar serve` (uvicorn subprocess on loopback): what only real
processes show. A live test's stream is lossless and paced, its CSV equals `quartercar
simulate`, a stuck client stalls nobody, kill -9 then restart leaves an interrupted run with
all but the last half second, and bad input never gives a 500."""

from __future__ import annotations

import io
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from live_agent import Agent
from live_server import Server, serving
from rig_runs import joining_mid_run, module_server, start, wait_end, wait_status
from websockets.sync.client import ClientConnection

from server.tracecsv import write_trace_csv
from sim.presets import preset
from sim.scenario import scenario_from_mapping
from sim.simulator import COLUMNS, simulate
from wire import qcs1 as protocol

pytestmark = pytest.mark.slow


server = module_server("live")


def read_run(ws: ClientConnection, timeout_s: float) -> tuple[list[dict[str, Any]],
                                                             list[protocol.Frame], list[float]]:
    """Messages and frames until the run's end event; frame arrival times. Checks the order
    docs/stream-protocol.md §Message order promises, and only that: run_started before the
    run's first frame and first event (a stats message may come anywhere)."""
    texts: list[dict[str, Any]] = []
    frames: list[protocol.Frame] = []
    arrivals: list[float] = []
    announced = False
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        message = ws.recv(timeout=deadline - time.monotonic())
        if isinstance(message, bytes):
            frames.append(protocol.decode_frame(message))
            assert announced, "a frame came before its run_started"
            arrivals.append(time.monotonic())
            continue
        doc = json.loads(message)
        texts.append(doc)
        announced = announced or doc["type"] == "run_started"
        assert doc["type"] != "event" or announced, f"{doc} came before its run_started"
        if doc["type"] == "event" and doc["kind"] in ("finished", "stopped", "failed",
                                                       "estop", "trip"):
            return texts, frames, arrivals
    raise AssertionError("the run's end never came on the stream")


def test_a_live_run_streams_every_sample_paced_and_its_csv_equals_simulate(
        server: Server) -> None:
    with server.stream() as _stuck, server.stream() as ws:  # _stuck connects, never reads
        hello = json.loads(ws.recv(timeout=5))
        assert hello["type"] == "hello"
        assert hello["protocol"] == "qcs1"
        assert hello["channels"] == list(COLUMNS)
        started = time.monotonic()
        run_id = server.post("/api/runs", json={"preset": "bump-passive"}).json()["id"]
        texts, frames, arrivals = read_run(ws, timeout_s=30)
        wall = time.monotonic() - started
    # stats has its own ticker, unordered against the run's messages (docs/stream-protocol.md
    # §Message order): only the run's own messages are in a promised order
    texts = [t for t in texts if t["type"] != "stats"]
    assert texts[0]["type"] == "run_started"
    assert texts[0]["run"]["id"] == run_id
    assert texts[0]["channels"] == list(COLUMNS)
    assert texts[-1]["type"] == "event" and texts[-1]["kind"] == "finished"
    sc = scenario_from_mapping(preset("bump-passive"))
    # lossless: contiguous indices from 0 to the last tick, every channel
    index = 0
    for f in frames:
        assert f.run_id == run_id
        assert f.first_index == index
        assert f.n_channels == len(COLUMNS)
        index += f.n_samples
    assert index == sc.ticks
    values = np.concatenate([f.rows() for f in frames])
    trace, _ = simulate(sc)
    np.testing.assert_array_equal(values, trace.data.astype(np.float32))
    # paced at the wall clock: 3 s of test never take less than 3 s (how much more is a
    # benchmark figure, bench/stream_benchmark.py); a frame holds at most 25 ms of the run
    assert wall > 2.9
    assert arrivals[-1] - arrivals[0] > 2.8
    assert len(frames) >= 20 * sc.duration_s
    # the CSV of the live run is byte-identical to quartercar simulate's
    out = io.StringIO()
    write_trace_csv(out, trace.data)
    assert server.get(f"/api/runs/{run_id}/csv").text == out.getvalue()
    run = server.get(f"/api/runs/{run_id}").json()
    assert run["status"] == "finished"
    clients = server.get("/api/stats").json()["clients"]
    assert all(c["frames_dropped"] >= 0 for c in clients)


def test_kill_9_mid_run_then_restart_leaves_an_interrupted_run(tmp_path: Path) -> None:
    data = tmp_path / "data"
    first = Server(data)
    first.start()
    try:
        long = {"scenario": {"name": "long", "road": {"kind": "sine", "amplitude_m": 0.002,
                                                      "frequency_hz": 3.0},
                             "duration_s": 20.0}}
        run_id = first.post("/api/runs", json=long).json()["id"]
        wait_status(first, run_id, {"running"}, timeout_s=10)
        running_since = time.monotonic()
        time.sleep(3.0)
        killed_at_s = time.monotonic() - running_since
        first.kill()
    finally:
        first.stop()
    second = Server(data)
    second.start()
    try:
        run = second.get(f"/api/runs/{run_id}").json()
        assert run["status"] == "interrupted"
        lines = second.get(f"/api/runs/{run_id}/csv").text.splitlines()
        rows = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
        # everything but the last half second before the kill was stored (0.1 s of slack
        # for seeing the status turn "running")
        assert len(rows) >= (killed_at_s - 0.5 - 0.1) * 1000
        offline = simulate(scenario_from_mapping(long["scenario"]))[0].data[: len(rows)]
        np.testing.assert_array_equal(rows[:, :18], offline[:, :18])
    finally:
        second.stop()


@pytest.mark.parametrize(("method", "path", "body"), [
    ("post", "/api/runs", {"scenario": {"duration_s": -5}}),
    ("post", "/api/runs", {"scenario": {"duration_s": 1e12}}),
    ("post", "/api/runs", {"scenario": {"duration_s": "long"}}),
    ("post", "/api/runs", {"scenario": {"road": {"kind": "volcano"}}}),
    ("post", "/api/runs", {"scenario": {"controller": {"kind": "lqr", "K": ["a", 1, 2, 3]}}}),
    ("post", "/api/runs", b"{oops"),
    ("get", "/api/runs/123456", None),
    ("get", "/api/runs/123456/csv", None),
    ("get", "/api/runs/-1", None),
    ("get", "/api/bode?points=abc", None),
])
def test_bad_input_over_http_is_4xx_never_500(server: Server, method: str, path: str,
                                              body: object) -> None:
    before = server.get("/api/runs").json()
    if isinstance(body, bytes):
        r = server.post(path, content=body, headers={"content-type": "application/json"})
    elif method == "post":
        r = server.post(path, json=body)
    else:
        r = server.get(path)
    assert r.status_code in (404, 422), (r.status_code, r.text)
    assert server.get("/api/runs").json() == before
    assert os.path.isdir(server.data)


def test_a_client_joining_a_simulated_run_is_told_its_channels(server: Server) -> None:
    run_id = start(server, {"name": "joined", "duration_s": 20.0,
                            "road": {"kind": "sine", "amplitude_m": 0.001,
                                     "frequency_hz": 1.0}})
    try:
        wait_status(server, run_id, {"running"}, timeout_s=20)
        hello, frame = joining_mid_run(server, run_id)
    finally:
        server.post(f"/api/runs/{run_id}/stop")
    assert hello["run"] == {"id": run_id, "name": "joined", "status": "running"}
    assert hello["channels"] == list(COLUMNS)
    assert len(hello["channels"]) == len(hello["units"]) == frame.n_channels
    assert wait_end(server, run_id)["status"] == "stopped"


def test_a_client_joining_a_network_rig_run_is_told_the_rigs_channels(
        tmp_path: Path) -> None:
    """A network rig's frames carry RIG_COLUMNS (28), not the simulator's 22: a client that
    joins during the run must be told those, or it cannot read the frames."""
    from sim.rigloop import RIG_COLUMNS, RIG_UNITS

    agent = Agent()
    agent.start()
    try:
        with serving(tmp_path / "data", rig=agent.url, rig_key=agent.key_file) as rig:
            idle = json.loads(_first_message(rig))
            assert idle["run"] is None and idle["channels"] == list(RIG_COLUMNS)
            scenario = preset("bump-lqr-actuator")
            scenario["duration_s"] = 20.0
            run_id = start(rig, scenario)
            try:
                wait_status(rig, run_id, {"running"}, timeout_s=30)
                hello, frame = joining_mid_run(rig, run_id)
            finally:
                rig.post(f"/api/runs/{run_id}/stop")
            assert hello["run"]["id"] == run_id
            assert hello["channels"] == list(RIG_COLUMNS)
            assert hello["units"] == [RIG_UNITS[c] for c in RIG_COLUMNS]
            assert len(hello["channels"]) == frame.n_channels == len(RIG_COLUMNS)
            assert wait_end(rig, run_id)["status"] == "stopped"
    finally:
        agent.stop()


def _first_message(server: Server) -> str:
    with server.stream() as ws:
        return str(ws.recv(timeout=10))
