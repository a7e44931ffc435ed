"""Benchmark of the loop supervision (docs/safety.md, "Loop supervision"): how long the rig
is without a loop process after a SIGKILL, with the warm spare and without it.

    .venv/bin/python bench/restart_benchmark.py --repeats 3

For each mode (spare, then no spare: the reference, measured in the same run) it starts a
LoopWorker and its Supervisor (server/supervisor.py), waits until the spare (if any) is
ready, then per repeat: starts a 30 s realtime run, SIGKILLs the loop process, and measures
from the kill to

- "failed": the run's RunEnded "failed" from poll();
- "ready": a new loop process is up (the supervisor's problem cleared);
- "run": a 0.5 s fast run on it has finished;

and prints each repeat and the median, with the ratio spare / no spare of "ready". Machines
are shared and noisy: compare the ratio. A benchmark, not a test: exit status 0 whatever the
figures.
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import sys
import time

from server.loopmessages import Message, RunEnded, RunStarted
from server.supervisor import RestartBackoff, Supervisor
from server.worker import LoopWorker
from sim.params import RigConfig
from sim.presets import preset
from sim.scenario import scenario_from_mapping

LONG = scenario_from_mapping(dict(preset("bump-passive"), duration_s=30.0))
SHORT = scenario_from_mapping(dict(preset("bump-passive"), duration_s=0.5,
                                   road={"kind": "bump", "start_s": 0.1}))


def until_end(worker: LoopWorker, run_id: int, timeout_s: float = 120.0) -> RunEnded:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for m in worker.poll(timeout_s=0.02):
            if isinstance(m, RunEnded) and m.run_id == run_id:
                return m
    raise RuntimeError(f"run {run_id} did not end")


def one_kill(worker: LoopWorker, supervisor: Supervisor, run_id: int) -> dict[str, float]:
    worker.start_run(run_id, LONG, "realtime")
    seen: list[Message] = []
    while not any(isinstance(m, RunStarted) for m in seen):
        seen += worker.poll(timeout_s=0.02)
    pid = worker.pid
    assert pid is not None
    os.kill(pid, signal.SIGKILL)
    killed = time.monotonic()
    ended = until_end(worker, run_id)
    failed = time.monotonic() - killed
    if ended.status != "failed":
        raise RuntimeError(f"the killed run ended {ended.status}")
    while supervisor.problem is not None or not worker.alive or worker.pid == pid:
        time.sleep(0.005)
    ready = time.monotonic() - killed
    worker.start_run(run_id + 1, SHORT, "fast")
    if until_end(worker, run_id + 1).status != "finished":
        raise RuntimeError("the run after the restart did not finish")
    return {"failed": failed, "ready": ready, "run": time.monotonic() - killed}


def measure(spare: bool, repeats: int) -> list[dict[str, float]]:
    out = []
    with LoopWorker(RigConfig()) as worker:
        supervisor = Supervisor(worker, RestartBackoff(stable_s=0.001), spare=spare,
                                interval_s=0.02)  # every kill counts as a first death
        supervisor.start()
        try:
            for k in range(repeats):
                deadline = time.monotonic() + 300.0
                while spare and not worker.spare_ready:
                    if time.monotonic() > deadline:
                        raise RuntimeError("the spare never got ready")
                    time.sleep(0.05)
                figures = one_kill(worker, supervisor, 10 * k + 1)
                out.append(figures)
                print(f"  {'spare' if spare else 'no spare'} #{k + 1}: " + ", ".join(
                    f"{name} {value:.2f} s" for name, value in figures.items()), flush=True)
        finally:
            supervisor.stop()
            supervisor.join(timeout=10.0)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    medians = {}
    for spare in (True, False):
        runs = measure(spare, args.repeats)
        medians[spare] = {name: statistics.median(r[name] for r in runs) for name in runs[0]}
        print(f"{'spare' if spare else 'no spare (reference)'}, median of {args.repeats}: "
              + ", ".join(f"{n} {v:.2f} s" for n, v in medians[spare].items()), flush=True)
    ratio = medians[True]["ready"] / medians[False]["ready"]
    print(f"ready after a SIGKILL, spare / no spare: {ratio:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
