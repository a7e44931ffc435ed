"""Benchmark of the live stream (docs/stream-protocol.md): N reading clients and one stuck
client on a real server.

    .venv/bin/python bench/stream_benchmark.py [--clients 50] [--duration 10] [--repeats 1]

Starts `quartercar serve` (python -m server.cli serve) on a free loopback port with a temporary
data folder, then runs live realtime tests of `duration` s at 1 kHz, every channel (a 5 mm, 2 Hz
sine road, ideal actuator, LQR ride-moderate):

1. a 1 s warm-up run (first-run imports and caches), not measured;
2. the baseline: the same test with 0 stream clients;
3. the loaded run (`--repeats` times): this script opens ONE stuck client (a raw socket with a
   small receive buffer that completes the WebSocket handshake and then never reads), then one
   client process (multiprocessing, normal priority) runs N readers on one asyncio event loop;
   each reader decodes every binary frame with wire.qcs1.decode_frame and keeps only its
   indices, sample counts and arrival times (time.perf_counter: the host's monotonic clock).

Measured, with the goals:
- delivery: every reader's frames are contiguous from index 0 to ticks-1 with every channel,
  and GET /api/stats counts no dropped frame for any reader (goal: all samples);
- frame delay: arrival time minus the due time of the frame's last sample,
  t0_monotonic_s (run_started) + last_index / rate_hz, p50/p99/max over all readers
  (goal: p99 < 15 ms);
- stream CPU: user+sys CPU time (/proc/PID/stat) of the web process (not its loop child) from
  POST /api/runs to the run's end, as % of one core, loaded minus baseline (goal: <= 20 %);
- loop lateness p50/p99/max and overruns of the loaded run, from GET /api/stats (goal: p99 < 1 ms);
- the stuck client's frames sent/dropped (from /api/stats), and the total wall time.
The readers offer permessage-deflate as browsers do (the server then compresses every frame
for every client); --no-deflate measures without it. For context it also prints the CPU of the
loop process, of the client process and of every other process on the machine (which a shared
2-core machine needs to judge the figures). With --repeats > 1 the loaded figures are
medians. A benchmark, not a test: the exit status is 0 whatever the figures.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import contextlib
import json
import multiprocessing as mp
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np

from wire import qcs1 as protocol

ROOT = Path(__file__).resolve().parent.parent
END_KINDS = ("finished", "stopped", "failed", "estop", "trip")
CLK_TCK = os.sysconf("SC_CLK_TCK")
HTTP = urllib.request.build_opener(urllib.request.ProxyHandler({}))  # loopback: no proxy


def scenario(duration_s: float) -> dict[str, Any]:
    return {"name": "bench-stream-sine-lqr", "duration_s": duration_s, "control_rate_hz": 1000.0,
            "road": {"kind": "sine", "amplitude_m": 0.005, "frequency_hz": 2.0},
            "controller": {"kind": "lqr", "weights": "ride-moderate"},
            "actuator": {"kind": "ideal"}}


def stat(pid: int) -> list[str]:
    """/proc/PID/stat after the command name: fields 3, 4, … of proc(5) from index 0."""
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[1].split()


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process `pid` (all its threads, not its children)."""
    fields = stat(pid)
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime and stime


def all_cpu_s() -> dict[int, float]:
    """cpu_s of every process on this machine, by pid (those that can be read)."""
    found = {}
    for pid in (int(e) for e in os.listdir("/proc") if e.isdigit()):
        with contextlib.suppress(OSError, ValueError, IndexError):
            found[pid] = cpu_s(pid)
    return found


def loop_process(pid: int) -> dict[str, int]:
    """{"the loop process": its pid}: the child of `pid` started by multiprocessing spawn."""
    for child in (int(e) for e in os.listdir("/proc") if e.isdigit()):
        with contextlib.suppress(OSError, ValueError, IndexError), \
                open(f"/proc/{child}/cmdline", "rb") as f:
            if int(stat(child)[1]) == pid and b"spawn_main" in f.read():
                return {"the loop process": child}
    return {}


def api(port: int, path: str, body: dict[str, Any] | None = None) -> Any:
    data = None if body is None else json.dumps(body).encode()
    request = urllib.request.Request(f"http://127.0.0.1:{port}{path}", data=data,
                                     headers={"Content-Type": "application/json"})
    with HTTP.open(request, timeout=10) as response:
        return json.load(response)


def start_server(data: Path, log: Path) -> tuple[subprocess.Popen[bytes], int]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    with open(log, "wb") as err:
        proc = subprocess.Popen([sys.executable, "-m", "server.cli", "serve", "--port", str(port),
                                 "--data", str(data)], cwd=ROOT, stdout=subprocess.DEVNULL,
                                stderr=err)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"the server exited:\n{log.read_text()}")
        try:
            api(port, "/api/health")
            return proc, port
        except OSError:
            time.sleep(0.1)
    proc.kill()
    raise SystemExit("the server did not come up within 60 s")


# --- the client process ----------------------------------------------------------------------

def stuck_client(port: int) -> socket.socket:
    """A WebSocket that completes the handshake and then never reads: its buffers fill."""
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(f"GET /api/stream HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
              f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
              "Sec-WebSocket-Version: 13\r\n\r\n".encode())
    head = b""
    while b"\r\n\r\n" not in head:
        head += s.recv(1)  # byte by byte: stop at the end of the response's head
    if not head.startswith(b"HTTP/1.1 101"):
        raise RuntimeError(f"stuck client refused: {head[:60]!r}")
    return s


async def reader(ws: Any) -> dict[str, Any]:
    """One reading client until its run's end event: indices, counts, delays."""
    run_id = t0 = rate = None
    n_channels = first = nxt = None
    gaps = samples = bad_channels = 0
    delays: list[float] = []
    async for message in ws:
        now = time.perf_counter()
        if isinstance(message, bytes):
            frame = protocol.decode_frame(message)
            if frame.run_id != run_id:
                continue
            if first is None:
                first = nxt = frame.first_index
            gaps += frame.first_index != nxt
            bad_channels += frame.n_channels != n_channels
            samples += frame.n_samples
            nxt = frame.next_index
            delays.append(now - (t0 + (frame.next_index - 1) / rate))
        elif not message.startswith('{"type":"stats"'):  # stats: not needed, not parsed
            doc = json.loads(message)
            if doc["type"] == "run_started":
                run_id, t0, rate = doc["run"]["id"], doc["t0_monotonic_s"], doc["rate_hz"]
                n_channels = len(doc["channels"])
            elif doc["type"] == "event" and doc["run"] == run_id and doc["kind"] in END_KINDS:
                break
    return {"first": first, "end": nxt, "gaps": gaps, "samples": samples,
            "bad_channels": bad_channels, "delays": np.array(delays)}


async def clients_main(port: int, n: int, deflate: bool, conn: Any) -> None:
    from websockets.asyncio.client import connect

    url = f"ws://127.0.0.1:{port}/api/stream"
    compression = "deflate" if deflate else None
    sockets = await asyncio.gather(*(connect(url, max_size=2**24, compression=compression)
                                     for _ in range(n)))
    for ws in sockets:
        json.loads(await ws.recv())  # hello
    conn.send("ready")
    results = await asyncio.gather(*(reader(ws) for ws in sockets))
    conn.send(results)
    await asyncio.to_thread(conn.recv)  # the main process has read /api/stats
    await asyncio.gather(*(ws.close() for ws in sockets))


def client_process(port: int, n: int, deflate: bool, conn: Any) -> None:
    try:
        import uvloop  # lighter for the clients; plain asyncio otherwise

        uvloop.run(clients_main(port, n, deflate, conn))
    except ImportError:
        asyncio.run(clients_main(port, n, deflate, conn))


# --- the runs --------------------------------------------------------------------------------

def timed_run(port: int, server_pid: int, duration: float, others: dict[str, int]
              ) -> dict[str, Any]:
    """One live run, POST to its end; CPU (% of a core) of the web process, of `others`, and
    of everything else on the machine."""
    pids = {"web": server_pid, **others}
    before = all_cpu_s()
    start = time.perf_counter()
    run_id = api(port, "/api/runs", {"scenario": scenario(duration), "pace": "realtime"})["id"]
    deadline = start + duration + 60
    while api(port, f"/api/runs/{run_id}")["status"] in ("queued", "running"):
        if time.perf_counter() > deadline:
            raise SystemExit(f"run {run_id} did not end")
        time.sleep(0.25)
    wall = time.perf_counter() - start
    after = all_cpu_s()
    used = {pid: (after[pid] - before.get(pid, 0.0)) / wall * 100 for pid in after}
    cpu = {name: used.get(pid, 0.0) for name, pid in pids.items()}
    mine = {*pids.values(), os.getpid()}  # this script's own polling is not counted
    cpu["other processes (not ours)"] = sum(v for pid, v in used.items() if pid not in mine)
    return {"run": run_id, "wall": wall, "cpu": cpu}


def loaded_run(port: int, server_pid: int, loop: dict[str, int], n: int, duration: float,
               deflate: bool) -> dict[str, Any]:
    stuck = stuck_client(port)
    deadline = time.perf_counter() + 10
    while not (ids := [c["id"] for c in api(port, "/api/stats")["clients"]]):
        if time.perf_counter() > deadline:
            raise SystemExit("the stuck client never showed in /api/stats")
        time.sleep(0.05)
    stuck_id = ids[0]
    parent, child = mp.get_context("spawn").Pipe()
    proc = mp.get_context("spawn").Process(target=client_process, args=(port, n, deflate, child),
                                           daemon=True)
    proc.start()
    try:
        if not parent.poll(60) or parent.recv() != "ready":
            raise SystemExit("the client process did not connect")
        connected = len(api(port, "/api/stats")["clients"])
        run = timed_run(port, server_pid, duration, {**loop, "the client process": proc.pid})
        if not parent.poll(30):
            raise SystemExit("the readers did not see the run's end")
        readers = parent.recv()
        stats = api(port, "/api/stats")  # while every client is still connected
        parent.send("close")
        proc.join(30)
    finally:
        stuck.close()
        if proc.is_alive():
            proc.terminate()
    ticks = stats["loop"]["ticks"]
    (stuck_stats,) = [c for c in stats["clients"] if c["id"] == stuck_id]
    listed = [c for c in stats["clients"] if c["id"] != stuck_id]
    complete = sum(r["first"] == 0 and r["end"] == ticks and r["gaps"] == 0
                   and r["samples"] == ticks and r["bad_channels"] == 0 for r in readers)
    delays = np.concatenate([r["delays"] for r in readers]) * 1e3 if readers else np.zeros(1)
    return {**run, "connected": connected, "ticks": ticks, "loop": stats["loop"],
            "complete": complete, "reader_drops": sum(c["frames_dropped"] for c in listed),
            "frames": len(delays), "stuck_sent": stuck_stats["frames_sent"],
            "stuck_dropped": stuck_stats["frames_dropped"],
            "delay": [float(np.percentile(delays, q)) for q in (50, 99, 100)]}


def report(n: int, duration: float, deflate: bool, base: dict[str, Any],
           runs: list[dict[str, Any]], wall: float) -> None:
    def med(get: Any) -> float:
        return float(statistics.median(get(r) for r in runs))

    how = f"median of {len(runs)}" if len(runs) > 1 else "1 run"
    loop = lambda key: med(lambda r: r["loop"][key] or 0.0)  # noqa: E731
    stream_cpu = med(lambda r: r["cpu"]["web"]) - base["cpu"]["web"]
    all_ok = all(r["complete"] == n and r["reader_drops"] == 0 for r in runs)
    p50, p99, pmax = (med(lambda r, i=i: r["delay"][i]) for i in range(3))
    print(f"\nstream benchmark: {n} reading clients + 1 stuck, {duration:g} s at 1 kHz, "
          f"{runs[0]['ticks']} ticks, permessage-deflate {'on' if deflate else 'off'}, {how}")
    print(f"  clients connected: {', '.join(str(r['connected']) for r in runs)}; frames received"
          f" by all readers: {', '.join(str(r['frames']) for r in runs)}")
    complete = ", ".join(f"{r['complete']}" for r in runs)
    rows = [
        ("every reader got every sample", f"{complete} of {n} complete, "
         f"{sum(r['reader_drops'] for r in runs)} frames dropped", "all samples", all_ok),
        ("frame delay p50 / p99 / max", f"{p50:.2f} / {p99:.2f} / {pmax:.2f} ms",
         "p99 < 15 ms", p99 < 15.0),
        ("stream CPU (web process)",
         f"{stream_cpu:.1f} % ({med(lambda r: r['cpu']['web']):.1f} - "
         f"{base['cpu']['web']:.1f} at 0 clients)", "<= 20 % of a core", stream_cpu <= 20.0),
        ("loop lateness p50 / p99 / max",
         f"{loop('lateness_p50_ms'):.3f} / {loop('lateness_p99_ms'):.3f} / "
         f"{loop('lateness_max_ms'):.3f} ms, {loop('overruns'):.0f} overruns",
         "p99 < 1 ms", loop("lateness_p99_ms") < 1.0),
    ]
    width = max(len(r[1]) for r in rows)
    print(f"\n  {'measure':<32}{'value':<{width + 2}}{'goal':<20}result")
    for name, value, goal, ok in rows:
        print(f"  {name:<32}{value:<{width + 2}}{goal:<20}{'PASS' if ok else 'FAIL'}")
    print("\n  for information:")
    print(f"  stuck client: frames sent {med(lambda r: r['stuck_sent']):.0f}, "
          f"dropped {med(lambda r: r['stuck_dropped']):.0f} (the kernel's socket buffers take "
          "megabytes of its frames before its outbox overflows)")
    for name in runs[0]["cpu"]:
        if name != "web":
            idle = f" (0 clients: {base['cpu'][name]:.1f} %)" if name in base["cpu"] else ""
            print(f"  CPU of {name}: {med(lambda r, k=name: r['cpu'][k]):.1f} %{idle}")
    print(f"  run wall time (POST to end): {med(lambda r: r['wall']):.2f} s; "
          f"total benchmark wall time: {wall:.1f} s")
    print(f"\ngoals met: {sum(r[3] for r in rows)}/{len(rows)}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--clients", type=int, default=50, help="reading clients (50)")
    parser.add_argument("--duration", type=float, default=10.0, help="seconds per run (10)")
    parser.add_argument("--repeats", type=int, default=1, help="loaded runs (1)")
    parser.add_argument("--no-deflate", action="store_true",
                        help="readers do not offer permessage-deflate (browsers do)")
    args = parser.parse_args()
    began = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="quartercar-stream-bench-") as tmp:
        proc, port = start_server(Path(tmp) / "data", Path(tmp) / "server.log")
        try:
            loop = loop_process(proc.pid)
            print(f"server pid {proc.pid} on port {port}, loop process {loop}; "
                  f"{os.cpu_count()} cores", flush=True)
            timed_run(port, proc.pid, 1.0, loop)  # warm-up
            base = timed_run(port, proc.pid, args.duration, loop)
            print(f"baseline (0 clients): web process {base['cpu']['web']:.1f} % of a core",
                  flush=True)
            runs = []
            for i in range(args.repeats):
                runs.append(loaded_run(port, proc.pid, loop, args.clients, args.duration,
                                       not args.no_deflate))
                print(f"loaded run {i + 1}/{args.repeats}: web process "
                      f"{runs[-1]['cpu']['web']:.1f} %, delay p99 {runs[-1]['delay'][1]:.2f} ms",
                      flush=True)
        finally:
            proc.send_signal(2)  # SIGINT: uvicorn's orderly shutdown
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    report(args.clients, args.duration, not args.no_deflate, base, runs,
           time.perf_counter() - began)
    return 0


if __name__ == "__main__":
    sys.exit(main())
