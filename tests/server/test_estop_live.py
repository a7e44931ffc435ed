"""Against a real `quartercar serve`: the e-stop during a realtime run under load (45
concurrent GET /api/bode of the largest allowed size and a client flooding pings) ends the
run "estopped" at once, and another stream client loses no sample frame.

The load runs in its own process, so that this process's stream reader is not held back by
the load's threads; the server's per-client queue is raised to 400 frames (10 s) so that a
scheduler hiccup of this test's own reader on a shared machine cannot count as a loss (the
loss this guards against was 16-30 s of samples)."""

from __future__ import annotations

import json
import multiprocessing
import threading
import time
from pathlib import Path
from typing import Any

import httpx2 as httpx
import pytest
from live_server import Server
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from server.settings import Settings
from wire import qcs1 as protocol

pytestmark = pytest.mark.slow
BODE_CLIENTS = 45
CAP = Settings.model_fields["bode_max_points"].default
LONG = {"scenario": {"name": "estop-under-load", "duration_s": 60.0,
                     "road": {"kind": "sine", "amplitude_m": 0.002, "frequency_hz": 2.0}}}
END_KINDS = ("finished", "stopped", "failed", "estop", "trip")


def load(port: int, stop: Any, in_flight: Any, answers: Any, closes: Any) -> None:
    """BODE_CLIENTS threads looping GET /api/bode?points=CAP and one flooding pings,
    reconnecting whenever it is closed, until `stop`. answers[0]: 200s, answers[1]: 503s;
    closes: flood connections the server closed with 1008."""
    url = f"http://127.0.0.1:{port}/api/bode?points={CAP}"
    lock = threading.Lock()

    def bode() -> None:
        with httpx.Client(timeout=120.0) as http:
            while not stop.is_set():
                with lock:
                    in_flight.value += 1
                try:
                    status = http.get(url).status_code
                except httpx.HTTPError:
                    status = 0
                finally:
                    with lock:
                        in_flight.value -= 1
                with lock:
                    if status in (200, 503):
                        answers[0 if status == 200 else 1] += 1

    def flood() -> None:
        while not stop.is_set():
            try:
                with connect(f"ws://127.0.0.1:{port}/api/stream", max_size=2**24,
                             max_queue=None) as ws:
                    while not stop.is_set():
                        ws.send('{"type": "ping"}')
            except ConnectionClosed as exc:
                if exc.rcvd is not None and exc.rcvd.code == 1008:
                    with lock:
                        closes.value += 1
            except OSError:
                time.sleep(0.05)

    threads = [threading.Thread(target=bode, daemon=True) for _ in range(BODE_CLIENTS)]
    threads.append(threading.Thread(target=flood, daemon=True))
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=180)


def test_the_estop_under_bode_load_and_a_ping_flood_ends_the_run_and_costs_no_sample(
        tmp_path: Path) -> None:
    server = Server(tmp_path / "data", env={"QUARTERCAR_CLIENT_QUEUE_FRAMES": "400"})
    server.start()
    ctx = multiprocessing.get_context("spawn")
    stop, in_flight, answers, closes = ctx.Event(), ctx.Value("i", 0), ctx.Array("i", 2), \
        ctx.Value("i", 0)
    loader = ctx.Process(target=load, args=(server.port, stop, in_flight, answers, closes),
                         daemon=True)
    frames: list[protocol.Frame] = []
    texts: list[dict[str, Any]] = []
    try:
        with server.stream() as ws:
            assert json.loads(ws.recv(timeout=10))["type"] == "hello"

            def read() -> None:
                """Until the run's end event and the frame holding its tick (an event comes
                before the frame that holds its index)."""
                deadline, last = time.monotonic() + 120, None
                while time.monotonic() < deadline:
                    if last is not None and frames and frames[-1].next_index > last:
                        return
                    message = ws.recv(timeout=deadline - time.monotonic())
                    if isinstance(message, bytes):
                        frames.append(protocol.decode_frame(message))
                        continue
                    texts.append(json.loads(message))
                    if texts[-1]["type"] == "event" and texts[-1]["kind"] in END_KINDS:
                        last = texts[-1]["index"]

            reader = threading.Thread(target=read, daemon=True)
            reader.start()
            run_id = server.post("/api/runs", json=LONG).json()["id"]
            loader.start()
            deadline = time.monotonic() + 60
            while answers[0] < 1 or closes.value < 1:  # bode answers, and a flood cut off
                assert time.monotonic() < deadline, "the load never got going"
                time.sleep(0.1)
            time.sleep(2.0)
            pressed = time.monotonic()
            r = httpx.post(f"{server.url}/api/estop", timeout=30.0)
            answer_s = time.monotonic() - pressed
            busy_at_answer = in_flight.value
            reader.join(timeout=60)
            assert not reader.is_alive(), "the run's end never came on the stream"
            stop.set()
            loader.join(timeout=120)
            clients = server.get("/api/stats").json()["clients"]
        run = server.get(f"/api/runs/{run_id}").json()
    finally:
        stop.set()
        if loader.is_alive():
            loader.kill()
        server.stop()
    assert r.status_code == 200
    assert r.json()["status"] == "estopped" and r.json()["run"] == run_id
    assert answer_s < 5.0  # it was 25 s before the fast path
    assert busy_at_answer > 0  # answered while bode requests were still running
    assert run["status"] == "estopped"
    (event,) = [e for e in run["events"] if e["kind"] == "estop"]
    (streamed,) = [t for t in texts if t["type"] == "event" and t["kind"] in END_KINDS]
    assert streamed["kind"] == "estop" and streamed["index"] == event["index"]
    # the reader lost nothing: contiguous frames from tick 0 to the zeroed tick
    index = 0
    for f in frames:
        if f.run_id != run_id:
            continue
        assert f.first_index == index
        index += f.n_samples
    assert index == event["index"] + 1
    reader_stats = max(clients, key=lambda c: c["frames_sent"])
    assert reader_stats["frames_dropped"] == 0
    assert closes.value >= 1  # the flood was closed with 1008 (and came back, and again)
