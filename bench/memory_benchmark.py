"""The loop process's memory over one long realtime run: RSS after 1 min and at the end.

Starts a LoopWorker on the simulated rig, runs one realtime run of --minutes (default 20)
at 1 kHz, reads every message like the web side does (and drops the rows), and prints the
loop process's resident set size (VmRSS of /proc/PID/status) after the first minute and at
the end, the difference and the growth per minute, against the goal: at most 30 MB more
after 20 min than after 1 min (docs/design/loop-process.md §Bounded memory).

    .venv/bin/python bench/memory_benchmark.py              # 20 min
    .venv/bin/python bench/memory_benchmark.py --minutes 3

Linux only (/proc). The code under test is whatever `server` imports from: run it with
PYTHONPATH set to another checkout to measure that one.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.loopmessages import RunEnded
from server.worker import LoopWorker
from sim.params import RigConfig
from sim.presets import preset
from sim.scenario import scenario_from_mapping

GOAL_MB = 30.0
FIRST_S = 60.0


def rss_mb(pid: int) -> float:
    """VmRSS of process pid [MB = 2^20 bytes]."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for pid {pid}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=20.0, help="run length [min]")
    args = parser.parse_args()
    run_s = args.minutes * 60.0
    mapping = dict(preset("bump-lqr"), duration_s=run_s + 5.0)
    with LoopWorker(RigConfig()) as worker:
        pid = worker.pid
        assert pid is not None
        rss_start = rss_mb(pid)
        worker.start_run(1, scenario_from_mapping(mapping), "realtime")
        t0 = time.monotonic()
        first: float | None = None
        ended: RunEnded | None = None
        next_note = t0 + 60.0
        while ended is None:
            for m in worker.poll(0.05):
                if isinstance(m, RunEnded):
                    ended = m
            now = time.monotonic()
            if first is None and now - t0 >= FIRST_S:
                first = rss_mb(pid)
            if now >= next_note:
                print(f"  {(now - t0) / 60:5.1f} min  RSS {rss_mb(pid):7.1f} MB", flush=True)
                next_note += 60.0
            if now - t0 >= run_s:
                last = rss_mb(pid)
                worker.stop_run(1)
                break
        else:
            last = rss_mb(pid)
        elapsed_min = (time.monotonic() - t0) / 60.0
    if first is None:
        print("the run ended before its first minute")
        return 1
    growth = last - first
    per_min = growth / max(1e-9, elapsed_min - FIRST_S / 60.0)
    print(f"loop process RSS: before the run {rss_start:.1f} MB, after 1 min {first:.1f} MB, "
          f"after {elapsed_min:.1f} min {last:.1f} MB")
    projected = per_min * (20.0 - FIRST_S / 60.0)
    verdict = "met" if abs(growth) <= GOAL_MB and abs(projected) <= GOAL_MB else "NOT met"
    print(f"difference {growth:+.1f} MB ({per_min:+.2f} MB/min, {projected:+.1f} MB over 19 "
          f"min at that rate); goal: within {GOAL_MB:g} MB from 1 to 20 min -> {verdict}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
