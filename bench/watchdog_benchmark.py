"""Benchmark of the network rig's watchdogs, both ways, on loopback (docs/safety.md).

    .venv/bin/python bench/watchdog_benchmark.py --repeats 3

Per repeat and case, a fresh `quartercar agent --virtual` and `quartercar serve --rig
udp://…` (free loopback ports, a temporary data folder, a rig key of their own), a 10 s
realtime run of "bump-lqr-actuator" at 1 kHz, then the fault:

    agent-stall   the agent freezes for 2 s, 1 s after the run's first command
                  (--stall-after 1 --stall-ms 2000): the server's watchdog must fail the run.
                  Figure: the silence the server measured when it tripped (its error text,
                  "no sample from the rig for N ms") against link.server_watchdog_ms.
    server-kill   the server's whole process group SIGKILLed 1 s into the run (the web and
                  the loop process at once): the agent's own watchdog must zero the duty.
                  Figure: the agent's "watchdog_trip" since_ms (last valid command to duty 0)
                  against link.agent_watchdog_ms.
    web-kill      only the web process SIGKILLed: the loop process sees its parent gone
                  within PARENT_CHECK_S and sends the agent an e-stop. Figure: the kill to the
                  agent's "estop" (or "watchdog_trip") log line, on the host's monotonic
                  clock, against PARENT_CHECK_S + link.agent_watchdog_ms (the later of the
                  two ways the duty goes to zero).

Prints every repeat and the median per case with its reference. A benchmark, not a test:
exit status 0 whatever the figures; 1 with one line on stderr when something failed to run.
The machine may be shared: the figures include its scheduling delays.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import signal
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from link_benchmark import start_agent
from rig_benchmark import CHILDREN, BenchError, start_server, stop
from stream_benchmark import api

from server.loopprocess import PARENT_CHECK_S
from sim.params import RigConfig
from wire import rigkey

SILENCE = re.compile(r"no sample from the rig for ([0-9.]+) ms")
LIVE = ("queued", "running")
FAULTS = {"agent-stall": ("--stall-after", "1.0", "--stall-ms", "2000"),
          "server-kill": (), "web-kill": ()}


def agent_lines(log: Path) -> list[dict[str, Any]]:
    out = []
    for text in log.read_text(errors="replace").splitlines():
        try:
            out.append(json.loads(text))
        except ValueError:
            continue
    return out


def wait_for(what: str, timeout_s: float, found: Any) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if (value := found()) is not None:
            return value
        time.sleep(0.01)
    raise BenchError(f"{what} did not happen within {timeout_s:g} s")


def one(tmp: Path, case: str, i: int) -> tuple[float, str]:
    """One repeat of a case; its figure [ms] and what the agent logged."""
    name = f"{case}-{i}"
    agent = start_agent(tmp, name, FAULTS[case])
    agent_log = tmp / f"agent-{name}.log"
    server = start_server(tmp, name, ["--rig", f"udp://127.0.0.1:{agent}",
                                      "--rig-key", str(tmp / "rig.key")])
    server_proc = CHILDREN[-1][0]
    presets = {p["name"]: p["scenario"] for p in api(server, "/api/presets")}
    run_id = api(server, "/api/runs", {"scenario": {**presets["bump-lqr-actuator"],
                                                    "duration_s": 10.0}})["id"]
    wait_for("the run's start", 30.0,
             lambda: True if api(server, f"/api/runs/{run_id}")["status"] == "running"
             else None)
    try:
        if case == "agent-stall":
            def ended() -> dict[str, Any] | None:
                run = api(server, f"/api/runs/{run_id}")
                return None if run["status"] in LIVE else dict(run)

            run = wait_for("the run's end", 30.0, ended)
            found = SILENCE.search(str(run["error"]))
            if run["status"] != "failed" or found is None:
                raise BenchError(f"the stalled agent's run ended {run['status']}: "
                                 f"{run['error']}")
            return float(found.group(1)), "server: rig watchdog"
        time.sleep(1.0)
        killed = time.monotonic()
        if case == "server-kill":
            os.killpg(server_proc.pid, signal.SIGKILL)
        else:
            server_proc.send_signal(signal.SIGKILL)

        def zeroed() -> dict[str, Any] | None:
            for line in agent_lines(agent_log):
                if line.get("state") in ("watchdog_trip", "estop") and line["t"] >= killed:
                    return line
            return None

        line = wait_for("the agent's zeroing", 10.0, zeroed)
        if case == "server-kill":
            if line["state"] != "watchdog_trip":
                raise BenchError(f"the agent logged {line['state']}, not its watchdog")
            return float(line["since_ms"]), "agent: watchdog_trip"
        return (float(line["t"]) - killed) * 1e3, f"agent: {line['state']}"
    finally:
        for proc, sig in reversed(CHILDREN):
            stop(proc, sig)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(server_proc.pid, signal.SIGKILL)  # a loop process web-kill left
        CHILDREN.clear()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3, help="repeats per case (3)")
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    link = RigConfig().link
    reference = {"agent-stall": (link.server_watchdog_ms, "link.server_watchdog_ms"),
                 "server-kill": (link.agent_watchdog_ms, "link.agent_watchdog_ms"),
                 "web-kill": (PARENT_CHECK_S * 1e3 + link.agent_watchdog_ms,
                              "PARENT_CHECK_S + link.agent_watchdog_ms (at most)")}
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    figures: dict[str, list[float]] = {case: [] for case in FAULTS}
    try:
        with tempfile.TemporaryDirectory(prefix="quartercar-watchdog-bench-") as name:
            tmp = Path(name)
            rigkey.create(tmp / "rig.key")
            for case in FAULTS:
                for i in range(args.repeats):
                    figure, what = one(tmp, case, i)
                    figures[case].append(figure)
                    print(f"  {case:<12} #{i + 1}  {figure:8.1f} ms  ({what})", flush=True)
    except (BenchError, OSError, KeyError, ValueError) as exc:
        print(f"watchdog_benchmark: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("watchdog_benchmark: interrupted", file=sys.stderr)
        return 1
    print("\nwatchdog benchmark: bump-lqr-actuator at 1 kHz on loopback, the rig file's "
          "defaults; median of the repeats against its reference")
    for case, values in figures.items():
        ref, what = reference[case]
        print(f"  {case:<12} {statistics.median(values):8.1f} ms   reference {ref:g} ms "
              f"({what})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
