"""Benchmark of the hardware loop over UDP on loopback: a virtual rig agent against the server.

    .venv/bin/python bench/rig_benchmark.py --duration 10 --repeats 3 [--drop 0.05]

Starts `quartercar agent --virtual` on a free UDP port and two `quartercar serve` on free
loopback ports with temporary data folders: one with --rig udp://127.0.0.1:PORT (the network
rig; the agent and this server share a rig key made in the temporary folder, so every
datagram carries its HMAC tag, docs/rig-protocol.md), one without --rig (the simulated rig,
the reference measured in the same run). After a
1 s warm-up run on each (not measured), every repeat runs the preset "bump-lqr-actuator"
(voice coil, LQR) for --duration s at 1 kHz, pace realtime, on the network rig and then on
the simulated one. From each run it reads GET /api/runs/{id} (status, n_samples, the "link"
event) and the final GET /api/stats, and prints per repeat and as the median over repeats:

- round trip p50 / p99 / max [ms]: a command sent to the sample that answers it, measured in
  the server's loop process (the link event);
- loop lateness p50 / p99 / max [ms] and overruns on both rigs, and the ratio network /
  simulated of lateness p99 (machines are shared and noisy: compare the ratio);
- samples lost and stale ticks (counts and % of ticks), achieved_hz, realtime_priority.

Goals: round trip p99 < 1 ms, loop lateness p99 < 1 ms (medians) and no tick missing
(n_samples == the scenario's ticks in every run). --drop F makes the agent lose a fraction
F of the datagrams each way (fault injection). A benchmark, not a test: exit status 0
whatever the figures; 1 with one line on stderr when something failed to run.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from stream_benchmark import api  # the same loopback JSON call (this folder is on the path)

from sim.scenario import scenario_from_mapping
from wire import rigkey

ROOT = Path(__file__).resolve().parent.parent
START_TIMEOUT_S = 120.0  # the first start after an edit of sim/ compiles (~30 s)
LIVE = ("queued", "running")
CHILDREN: list[tuple[subprocess.Popen[bytes], int]] = []  # each with the signal that stops it


class BenchError(RuntimeError):
    """Something failed to run: one line for the user."""


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def spawn(args: list[str], out: Path, stop_signal: int) -> subprocess.Popen[bytes]:
    with open(out, "wb") as log:  # its own session: a Ctrl-C here reaches only this script
        proc = subprocess.Popen([sys.executable, "-m", "server.cli", *args], cwd=ROOT,
                                stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    CHILDREN.append((proc, stop_signal))
    return proc


def wait_until(proc: subprocess.Popen[bytes], log: Path, what: str, ready: Any) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            tail = log.read_text(errors="replace").strip().splitlines()[-1:] or ["(no output)"]
            raise BenchError(f"{what} exited with code {proc.returncode}: {tail[0]}")
        if ready():
            return
        time.sleep(0.2)
    raise BenchError(f"{what} did not come up within {START_TIMEOUT_S:.0f} s")


def start_agent(tmp: Path, port: int, drop: float) -> None:
    log = tmp / "agent.log"
    proc = spawn(["agent", "--virtual", "--port", str(port), "--drop", str(drop), "--key",
                  str(tmp / "rig.key")], log, signal.SIGTERM)

    def listening() -> bool:
        first = log.read_text(errors="replace").split("\n", 1)
        return len(first) > 1 and json.loads(first[0]).get("state") == "listening"

    wait_until(proc, log, "the agent", listening)


def start_server(tmp: Path, name: str, rig: list[str]) -> int:
    port, log = free_port(socket.SOCK_STREAM), tmp / f"{name}.log"
    proc = spawn(["serve", "--port", str(port), "--data", str(tmp / name), *rig], log,
                 signal.SIGINT)

    def healthy() -> bool:
        try:
            return api(port, "/api/health")["status"] == "ok"
        except OSError:
            return False

    wait_until(proc, log, f"the {name} server", healthy)
    return port


def stop(proc: subprocess.Popen[bytes], sig: int) -> None:
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        proc.wait(15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def run_once(port: int, scenario: dict[str, Any]) -> dict[str, Any]:
    """One realtime run to its end: the run's record, its link event and the final stats."""
    run_id = api(port, "/api/runs", {"scenario": scenario, "pace": "realtime"})["id"]
    deadline = time.monotonic() + scenario["duration_s"] + 60
    while (run := api(port, f"/api/runs/{run_id}"))["status"] in LIVE:
        if time.monotonic() > deadline:
            raise BenchError(f"run {run_id} on port {port} did not end")
        time.sleep(0.2)
    if run["status"] != "finished":
        raise BenchError(f"run {run_id} on port {port} ended {run['status']}: {run['error']}")
    deadline = time.monotonic() + 10
    while not ((loop := api(port, "/api/stats")["loop"]).get("final")
               and loop["ticks"] == run["n_samples"]):
        if time.monotonic() > deadline:
            raise BenchError(f"no final stats for run {run_id} on port {port}")
        time.sleep(0.1)
    links = [e for e in run["events"] if e["kind"] == "link"]
    return {"n_samples": run["n_samples"], "loop": loop, "link": links[0] if links else None}


def report(runs: list[dict[str, Any]], ticks: int, drop: float) -> None:
    med = statistics.median

    def each(rig: str, part: str, *keys: str) -> list[Any]:
        """Per repeat: runs[i][rig][part][key], a tuple of them for several keys."""
        got = [tuple(r[rig][part][k] for k in keys) for r in runs]
        return got if len(keys) > 1 else [g[0] for g in got]

    def cells(values: list[Any], fmt: str = ".3f") -> list[str]:
        """Per repeat, then the median; tuples as a / b / c."""
        if isinstance(values[0], tuple):
            values = [*values, tuple(map(med, zip(*values, strict=True)))]
            return [" / ".join(format(x, fmt) for x in v) for v in values]
        return [format(v, fmt) for v in [*values, med(values)]]

    def counts(key: str) -> list[str]:
        values = each("net", "link", key)
        return [f"{v:.0f} ({v / ticks * 100:.2f} %)" for v in [*values, med(values)]]

    def both(key: str) -> list[tuple[Any, Any]]:
        return list(zip(each("net", "loop", key), each("sim", "loop", key), strict=True))

    q3 = ("p50", "p99", "max")
    rtt = each("net", "link", *(f"rtt_{q}_ms" for q in q3))
    late = {rig: each(rig, "loop", *(f"lateness_{q}_ms" for q in q3)) for rig in ("net", "sim")}
    ratio = [n[1] / s[1] if s[1] > 0 else float("inf")
             for n, s in zip(late["net"], late["sim"], strict=True)]
    n_samples = [f"{r['net']['n_samples']} / {r['sim']['n_samples']}" for r in runs]
    complete = all(r[rig]["n_samples"] == ticks for r in runs for rig in ("net", "sim"))
    rows = [
        ("network: round trip p50/p99/max [ms]", cells(rtt), "p99 < 1 ms",
         med(x[1] for x in rtt) < 1.0),
        ("network: loop lateness p50/p99/max [ms]", cells(late["net"]), "p99 < 1 ms",
         med(x[1] for x in late["net"]) < 1.0),
        ("network: overruns", cells(each("net", "loop", "overruns"), ".0f"), "", None),
        ("simulated: loop lateness p50/p99/max [ms]", cells(late["sim"]), "", None),
        ("simulated: overruns", cells(each("sim", "loop", "overruns"), ".0f"), "", None),
        ("lateness p99 network / simulated", cells(ratio, ".2f"), "", None),
        ("network: samples lost", counts("lost"), "", None),
        ("network: stale ticks", counts("stale_ticks"), "", None),
        ("n_samples network / simulated", [*n_samples, ""], f"all == {ticks}", complete),
        ("achieved_hz network / simulated", cells(both("achieved_hz"), ".2f"), "", None),
        ("realtime_priority network / simulated",
         [f"{a} / {b}" for a, b in both("realtime_priority")] + [""], "", None),
    ]
    heads = [f"repeat {i + 1}" for i in range(len(runs))] + ["median"]
    widths = [max(len(h), *(len(r[1][i]) for r in rows)) for i, h in enumerate(heads)]
    print(f"\nrig benchmark: bump-lqr-actuator, {ticks} ticks at 1 kHz, pace realtime, agent "
          f"--drop {drop:g}, {len(runs)} repeat(s); network rig vs simulated rig, same run\n")
    for name, row, goal, ok in [("measure", heads, "goal (median)", "result"), *rows]:
        text = "".join(f"{c:<{w + 2}}" for c, w in zip(row, widths, strict=True))
        verdict = ok if isinstance(ok, str) else "" if ok is None else "PASS" if ok else "FAIL"
        print(f"  {name:<42}{text}{goal:<16}{verdict}".rstrip())
    goals = [r[3] for r in rows if r[3] is not None]
    print(f"\ngoals met: {sum(goals)}/{len(goals)}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=10.0, help="seconds per run (10)")
    parser.add_argument("--repeats", type=int, default=3, help="runs on each rig (3)")
    parser.add_argument("--drop", type=float, default=0.0,
                        help="the agent's --drop: fraction of datagrams lost each way (0)")
    args = parser.parse_args()
    if args.repeats < 1 or args.duration <= 0:
        parser.error("--repeats must be >= 1 and --duration > 0")
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # SIGTERM too runs the finally
    began = time.perf_counter()
    try:
        with tempfile.TemporaryDirectory(prefix="quartercar-rig-bench-") as name:
            tmp = Path(name)
            try:
                agent_port = free_port(socket.SOCK_DGRAM)
                rigkey.create(tmp / "rig.key")  # its own key: never the one of the home folder
                start_agent(tmp, agent_port, args.drop)
                net_port = start_server(tmp, "network", ["--rig", f"udp://127.0.0.1:{agent_port}",
                                                         "--rig-key", str(tmp / "rig.key")])
                sim_port = start_server(tmp, "simulated", [])
                print(f"agent udp:{agent_port}, network server :{net_port}, simulated server "
                      f":{sim_port}; started in {time.perf_counter() - began:.1f} s", flush=True)
                presets = {p["name"]: p["scenario"] for p in api(net_port, "/api/presets")}
                scenario = {**presets["bump-lqr-actuator"], "duration_s": args.duration}
                for port in (net_port, sim_port):  # warm-up, not measured
                    run_once(port, {**scenario, "duration_s": 1.0})
                runs = []
                for i in range(args.repeats):
                    r = {"net": run_once(net_port, scenario), "sim": run_once(sim_port, scenario)}
                    if r["net"]["link"] is None:
                        raise BenchError("the network run has no link event")
                    runs.append(r)
                    print(f"repeat {i + 1}/{args.repeats}: round trip p99 "
                          f"{r['net']['link']['rtt_p99_ms']:.3f} ms, lateness p99 network "
                          f"{r['net']['loop']['lateness_p99_ms']:.3f} ms, simulated "
                          f"{r['sim']['loop']['lateness_p99_ms']:.3f} ms", flush=True)
            finally:
                for sig in (signal.SIGINT, signal.SIGTERM):
                    signal.signal(sig, signal.SIG_IGN)  # a second Ctrl-C: still clean up
                for proc, sig in reversed(CHILDREN):  # the servers first, then the agent
                    stop(proc, sig)
    except (BenchError, OSError, KeyError, ValueError) as exc:
        print(f"rig_benchmark: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("rig_benchmark: interrupted", file=sys.stderr)
        return 1
    report(runs, scenario_from_mapping(scenario).ticks, args.drop)
    print(f"total wall time: {time.perf_counter() - began:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
