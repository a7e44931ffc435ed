"""Benchmark of the e-stop under load: 50 presses on a real server, with and without load.

    .venv/bin/python bench/estop_benchmark.py [--presses 50] [--bode-clients 45] [--points N]

Starts `quartercar serve` (python -m server.cli serve) on a free loopback port with a temporary
data folder and one reading stream client (its own process) for the whole benchmark. Then two
phases of `--presses` e-stop presses each:

1. reference, no load;
2. under load: a load process runs `--bode-clients` threads, each looping
   GET /api/bode?points=N (N: the largest allowed, the server's bode_max_points default)
   as fast as the server answers (200 or 503, Retry-After not honoured), and one WebSocket
   client flooding {"type": "ping"} as fast as it can send, reconnecting whenever the
   server closes it.

One press: POST /api/runs (a 60 s realtime sine test), wait until it is "running", wait a
random 0.1-0.3 s (fixed seed), POST /api/estop on a new connection, wait until the run has
ended, read its `estop` event. Measured per press:
- answer: the e-stop's HTTP answer time, from before the TCP connect to the end of the
  answer (time.perf_counter), ms;
- latency: the press-to-tick `latency_ms` the loop recorded in the run's estop event (from
  the request's arrival in the app to the start of the zero-force tick);
- the answer's own latency_ms (null when the loop had not acted within 20 ms).
Printed per phase: p50/p99/max of answer and latency (goal under load: p99 <= 100 ms for
both), the presses whose run did not end "estopped", the reader's lost samples (gaps in its
frame indices, plus frames the server dropped for it), the bode answers (200/503) and the
flood connections closed with 1008, and the CPU the web process got (% of one core). With 50
presses p99 is nearly the max. A benchmark, not a test: the exit status is 0 whatever the
figures. It also prints the machine's load average: on a shared machine a web process that
gets a small share of a core answers late whatever its design.
"""

from __future__ import annotations

import argparse
import http.client
import json
import multiprocessing as mp
import os
import random
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from stream_benchmark import api, cpu_s, start_server  # the same server, call, CPU time

from server.settings import Settings
from wire import qcs1 as protocol

LONG = {"scenario": {"name": "bench-estop", "duration_s": 60.0,
                     "road": {"kind": "sine", "amplitude_m": 0.002, "frequency_hz": 2.0}}}
END_KINDS = ("finished", "stopped", "failed", "estop", "trip")


# --- the load process ------------------------------------------------------------------------

def load(port: int, clients: int, points: int, stop: Any, counts: Any,
         flooding: bool = True) -> None:
    """`clients` threads looping GET /api/bode and one ping flooder until `stop`;
    counts: [200s, 503s, other answers or errors, flood connections closed with 1008]."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    lock = threading.Lock()

    def add(i: int) -> None:
        with lock:
            counts[i] += 1

    def bode() -> None:
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=120)
        while not stop.is_set():
            try:
                conn.request("GET", f"/api/bode?points={points}")
                response = conn.getresponse()
                response.read()
                add({200: 0, 503: 1}.get(response.status, 2))
            except (OSError, http.client.HTTPException):
                add(2)
                conn.close()
                conn = http.client.HTTPConnection("127.0.0.1", port, timeout=120)
        conn.close()

    def flood() -> None:
        while not stop.is_set():
            try:
                with connect(f"ws://127.0.0.1:{port}/api/stream", max_size=2**24,
                             max_queue=None, proxy=None) as ws:
                    while not stop.is_set():
                        ws.send('{"type": "ping"}')
            except ConnectionClosed as exc:
                if exc.rcvd is not None and exc.rcvd.code == 1008:
                    add(3)
            except OSError:
                time.sleep(0.05)

    threads = [threading.Thread(target=bode, daemon=True) for _ in range(clients)]
    if flooding:
        threads.append(threading.Thread(target=flood, daemon=True))
    for t in threads:
        t.start()
    stop.wait()
    for t in threads:
        t.join(timeout=30)


# --- the reading client process --------------------------------------------------------------

def reader(port: int, ready: Any, stop: Any, lost: Any, frames: Any) -> None:
    """Read the stream until `stop`; lost: samples missing between a run's frames."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    expected: dict[int, int] = {}
    with connect(f"ws://127.0.0.1:{port}/api/stream", max_size=2**24, proxy=None) as ws:
        ws.recv(timeout=30)  # hello
        ready.set()
        while not stop.is_set():
            try:
                message = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except ConnectionClosed:
                return
            if isinstance(message, bytes):
                frame = protocol.decode_frame(message)
                nxt = expected.get(frame.run_id, 0)
                if frame.first_index != nxt:
                    lost.value += abs(frame.first_index - nxt)
                expected[frame.run_id] = frame.next_index
                frames.value += 1


# --- presses ---------------------------------------------------------------------------------

def wait_status(port: int, run_id: int, done: bool, timeout_s: float = 60.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        run: dict[str, Any] = api(port, f"/api/runs/{run_id}")
        if (run["status"] not in ("queued", "running")) if done else run["status"] == "running":
            return run
        time.sleep(0.01)
    raise SystemExit(f"run {run_id} never {'ended' if done else 'started'}")


def press_once(port: int, rng: random.Random) -> dict[str, Any]:
    run_id = api(port, "/api/runs", LONG)["id"]
    wait_status(port, run_id, done=False)
    time.sleep(rng.uniform(0.1, 0.3))
    t = time.perf_counter()
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
    conn.request("POST", "/api/estop")
    response = conn.getresponse()
    answer = json.loads(response.read())
    answer_ms = (time.perf_counter() - t) * 1e3
    conn.close()
    run = wait_status(port, run_id, done=True)
    events = [e for e in run["events"] if e["kind"] == "estop"]
    return {"answer_ms": answer_ms, "status": run["status"],
            "latency_ms": events[0]["latency_ms"] if events else None,
            "answer_latency_ms": answer.get("latency_ms")}


def phase(port: int, presses: int, seed: int, pid: int | None = None
          ) -> tuple[list[dict[str, Any]], float]:
    """The presses, and the CPU of process `pid` (the web process) meanwhile, % of a core."""
    rng = random.Random(seed)
    cpu, wall = cpu_s(pid) if pid else 0.0, time.monotonic()
    results = [press_once(port, rng) for _ in range(presses)]
    wall = time.monotonic() - wall
    return results, (100.0 * (cpu_s(pid) - cpu) / wall if pid else 0.0)


def figures(values: list[float]) -> str:
    if not values:
        return "no values"
    a = np.asarray(values)
    return (f"p50 {np.percentile(a, 50):8.2f}  p99 {np.percentile(a, 99):8.2f}  "
            f"max {a.max():8.2f} ms")


def report(name: str, results: list[dict[str, Any]], cpu: float, lost: int,
           dropped: int) -> None:
    answers = [r["answer_ms"] for r in results]
    latencies = [r["latency_ms"] for r in results if r["latency_ms"] is not None]
    print(f"{name}: {len(results)} presses; the web process used {cpu:.0f} % of a core")
    print(f"  e-stop HTTP answer       {figures(answers)}")
    print(f"  press-to-tick latency_ms {figures(latencies)}")
    print(f"  not ended 'estopped': {sum(r['status'] != 'estopped' for r in results)};  "
          f"answers without latency_ms (loop not seen within 20 ms): "
          f"{sum(r['answer_latency_ms'] is None for r in results)}")
    print(f"  the other stream client: {lost} samples missing in its frames, "
          f"{dropped} frames dropped for it by the server")


def reader_dropped(port: int) -> int:
    clients = api(port, "/api/stats")["clients"]
    return int(max(clients, key=lambda c: c["frames_sent"])["frames_dropped"]) if clients else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--presses", type=int, default=50, help="presses per phase (50)")
    parser.add_argument("--bode-clients", type=int, default=45, help="bode loopers (45)")
    cap = Settings.model_fields["bode_max_points"].default
    parser.add_argument("--points", type=int, default=cap, help=f"bode points ({cap})")
    parser.add_argument("--seed", type=int, default=1, help="random waits before presses (1)")
    parser.add_argument("--no-flood", action="store_true", help="load without the ping flood")
    args = parser.parse_args()
    ctx = mp.get_context("spawn")
    with tempfile.TemporaryDirectory() as tmp:
        proc, port = start_server(Path(tmp) / "data", Path(tmp) / "server.log")
        stop_reader, lost, frames = ctx.Event(), ctx.Value("q", 0), ctx.Value("q", 0)
        ready = ctx.Event()
        read = ctx.Process(target=reader, args=(port, ready, stop_reader, lost, frames),
                           daemon=True)
        read.start()
        if not ready.wait(timeout=120):
            raise SystemExit("the reading client did not connect")
        stop_load, counts = ctx.Event(), ctx.Array("q", 4)
        loader = ctx.Process(target=load, args=(port, args.bode_clients, args.points,
                                                stop_load, counts, not args.no_flood),
                             daemon=True)
        try:
            print(f"machine: {os.cpu_count()} CPUs, load average "
                  f"{' '.join(f'{v:.2f}' for v in os.getloadavg())}")
            phase(port, 2, args.seed)  # warm-up: first-run imports and caches
            lost_0, dropped_0 = lost.value, reader_dropped(port)
            reference, cpu_ref = phase(port, args.presses, args.seed, proc.pid)
            lost_1, dropped_1 = lost.value, reader_dropped(port)
            loader.start()
            deadline = time.monotonic() + 60
            while args.bode_clients and counts[0] < 1 and time.monotonic() < deadline:
                time.sleep(0.1)
            loaded, cpu_load = phase(port, args.presses, args.seed + 1, proc.pid)
            lost_2, dropped_2 = lost.value, reader_dropped(port)
            stop_load.set()
            loader.join(timeout=60)
            report("reference (no load)", reference, cpu_ref, lost_1 - lost_0,
                   dropped_1 - dropped_0)
            flood = "" if args.no_flood else ", one ping flood"
            report(f"under load ({args.bode_clients} x GET /api/bode?points={args.points} "
                   f"in a loop{flood})", loaded, cpu_load, lost_2 - lost_1,
                   dropped_2 - dropped_1)
            print(f"  load: bode answers 200: {counts[0]}, 503: {counts[1]}, other/errors: "
                  f"{counts[2]}; flood connections closed with 1008: {counts[3]}")
            print(f"  reader frames in all: {frames.value}")
            print(f"machine after: load average "
                  f"{' '.join(f'{v:.2f}' for v in os.getloadavg())}")
        finally:
            stop_load.set()
            stop_reader.set()
            for p in (loader, read):
                if p.is_alive():
                    p.join(timeout=10)
                if p.is_alive():
                    p.kill()
            proc.terminate()
            proc.wait(timeout=30)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
