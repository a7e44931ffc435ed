"""Benchmark of the link-quality safety: what a network rig does on a good, slow or lossy link.

    .venv/bin/python bench/link_benchmark.py --repeats 3

For each case, a `quartercar agent --virtual` with its fault injection and a `quartercar
serve --rig udp://…` driving it (free loopback ports, a temporary data folder):

    good        no fault (the reference, measured in the same run)
    delay-30    --delay-ms 30   (every answer 30 ms late)
    drop-0.2    --drop 0.2      (20 % of the datagrams lost each way, about 36 % of commands)
    drop-0.05   --drop 0.05     (5 % each way, about 10 %)

Each repeat starts the preset "bump-lqr-actuator" (LQR through the voice coil) for
--duration s at 1 kHz and prints what came of it: refused at the start (409, with the
measured round trip and delay), or the run's status, the start probe's median round trip,
the actuation delay d = ⌊rtt/T⌋ + 1 and the gains' delay margin [periods], the windowed
median round trip and loss at the end, and a link trip's time [s] and value. The rig file's
defaults apply (docs/safety.md §Link quality: link.max_rtt_ms 20, link.max_loss_fraction
0.2, link.window_s 1). A benchmark, not a test: exit status 0 whatever the figures; 1 with
one line on stderr when something failed to run.
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import socket
import sys
import tempfile
import time
import urllib.error
from pathlib import Path
from typing import Any

from rig_benchmark import CHILDREN, BenchError, free_port, spawn, start_server, stop, wait_until
from stream_benchmark import api

from wire import rigkey

CASES = (("good", ()), ("delay-30", ("--delay-ms", "30")),
         ("drop-0.2", ("--drop", "0.2", "--seed", "11")),
         ("drop-0.05", ("--drop", "0.05", "--seed", "7")))
LIVE = ("queued", "running")
REFUSED = re.compile(r"round trip is ([0-9.]+) ms .*acts ([0-9]+) periods late, and its gains "
                     r"are stable only up to ([0-9]+)")


def start_agent(tmp: Path, name: str, options: tuple[str, ...]) -> int:
    port, log = free_port(socket.SOCK_DGRAM), tmp / f"agent-{name}.log"
    proc = spawn(["agent", "--virtual", "--port", str(port), "--key", str(tmp / "rig.key"),
                  *options], log, signal.SIGTERM)

    def listening() -> bool:
        first = log.read_text(errors="replace").split("\n", 1)
        return len(first) > 1 and json.loads(first[0]).get("state") == "listening"

    wait_until(proc, log, f"the {name} agent", listening)
    return port


def attempt(port: int, scenario: dict[str, Any]) -> dict[str, Any]:
    """One run: refused (with its reason) or to its end (status, link event, trip)."""
    try:
        run_id = api(port, "/api/runs", {"scenario": scenario})["id"]
    except urllib.error.HTTPError as exc:
        detail = json.loads(exc.read() or b"{}").get("detail", "")
        return {"refused": exc.code, "detail": str(detail)}
    deadline = time.monotonic() + scenario["duration_s"] + 60
    while (run := api(port, f"/api/runs/{run_id}"))["status"] in LIVE:
        if time.monotonic() > deadline:
            raise BenchError(f"run {run_id} on port {port} did not end")
        time.sleep(0.1)
    links = [e for e in run["events"] if e["kind"] == "link"]
    trips = [e for e in run["events"] if e["kind"] == "trip"]
    return {"status": run["status"], "error": run["error"], "n_samples": run["n_samples"],
            "link": links[0] if links else {}, "trip": trips[0] if trips else None}


def line(name: str, i: int, r: dict[str, Any]) -> str:
    if "refused" in r:
        found = REFUSED.search(r["detail"])
        what = (f"rtt {found.group(1)} ms, d = {found.group(2)}, margin {found.group(3)}"
                if found else r["detail"][:120])
        return f"  {name:<10} #{i + 1}  refused {r['refused']}: {what}"
    link, trip = r["link"], r["trip"]

    def f(key: str, fmt: str = ".3f") -> str:
        value = link.get(key)
        return "–" if value is None else format(value, fmt)

    text = (f"  {name:<10} #{i + 1}  {r['status']:<8} probe rtt {f('start_rtt_ms')} ms, "
            f"d = {f('delay_ticks', 'd')}, margin {f('delay_margin_ticks', 'd')}; window rtt "
            f"p50 {f('window_rtt_p50_ms')} ms, loss {f('window_loss', '.1%')}")
    if trip is not None:
        text += f"; trip {trip['limit']} at {trip['t']:.3f} s, value {trip.get('value', 0):.4g}"
    return text


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=3.0, help="seconds per run (3)")
    parser.add_argument("--repeats", type=int, default=3, help="runs per case (3)")
    args = parser.parse_args()
    if args.repeats < 1 or args.duration <= 0:
        parser.error("--repeats must be >= 1 and --duration > 0")
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # SIGTERM too runs the finally
    began = time.perf_counter()
    results: list[tuple[str, list[dict[str, Any]]]] = []
    try:
        with tempfile.TemporaryDirectory(prefix="quartercar-link-bench-") as name:
            tmp = Path(name)
            rigkey.create(tmp / "rig.key")  # its own key: never the one of the home folder
            try:
                for case, options in CASES:
                    agent = start_agent(tmp, case, options)
                    server = start_server(tmp, case, ["--rig", f"udp://127.0.0.1:{agent}",
                                                      "--rig-key", str(tmp / "rig.key")])
                    presets = {p["name"]: p["scenario"] for p in api(server, "/api/presets")}
                    scenario = {**presets["bump-lqr-actuator"], "duration_s": args.duration}
                    runs = []
                    for i in range(args.repeats):
                        runs.append(attempt(server, scenario))
                        print(line(case, i, runs[-1]), flush=True)
                        time.sleep(1.0)  # the rig comes to rest
                    results.append((case, runs))
                    for proc, sig in reversed(CHILDREN):
                        stop(proc, sig)
                    CHILDREN.clear()
            finally:
                for sig in (signal.SIGINT, signal.SIGTERM):
                    signal.signal(sig, signal.SIG_IGN)  # a second Ctrl-C: still clean up
                for proc, sig in reversed(CHILDREN):  # the server first, then the agent
                    stop(proc, sig)
    except (BenchError, OSError, KeyError, ValueError) as exc:
        print(f"link_benchmark: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("link_benchmark: interrupted", file=sys.stderr)
        return 1
    print("\nlink benchmark: bump-lqr-actuator at 1 kHz, the rig file's default [link] limits;"
          " the good link is the reference of the same run")
    for case, runs in results:
        outcomes = sorted({"refused" if "refused" in r else r["status"] for r in runs})
        print(f"  {case:<10} {', '.join(outcomes)}")
    print(f"total wall time: {time.perf_counter() - began:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
