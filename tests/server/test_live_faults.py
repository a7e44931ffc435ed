"""Faults against a real `quartercar serve` (uvicorn subprocess on loopback), as
docs/safety.md §Storage failure and §Loop supervision describe them:

- the data folder on a small tmpfs that fills during a run: the run trips (e-stop, actuator
  at zero) and ends "failed" with the storage reason, the API answers, new runs are refused
  with that reason until space is freed, then a run works, and nothing stored before is lost;
- the loop process killed with SIGKILL mid-run: the run fails with the signal, /api/health
  says degraded, and a new run starts and finishes on the replaced process.

Measured times are printed (pytest -s); the bounds asserted are generous on purpose.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import signal
import subprocess
import time
from collections.abc import Iterator
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from live_server import Server, serving
from rig_runs import wait_status

from server.tracecsv import write_trace_csv
from sim.presets import preset
from sim.scenario import scenario_from_mapping
from sim.simulator import COLUMNS, simulate
from wire import qcs1 as protocol

pytestmark = pytest.mark.slow

DUTY, V_COIL = COLUMNS.index("duty"), COLUMNS.index("v_coil")
HEADROOM_BYTES = 1_500_000
"""Space left on the tmpfs when the long run starts: it fills within seconds at 1 kHz."""


def wait_health(server: Server, status: str, timeout_s: float) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        health: dict[str, Any] = server.get("/api/health").json()
        if health["status"] == status:
            return health
        time.sleep(0.02)
    raise AssertionError(f"/api/health never said {status}")


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 24 MB tmpfs, mounted for the test and unmounted after it."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root (CI runs the tests as root)")
    if shutil.which("mount") is None or shutil.which("umount") is None:
        pytest.skip("no mount/umount on this system")
    where = tmp_path / "small"
    where.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=24m", "tmpfs", str(where)],
                   check=True, capture_output=True)
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False, capture_output=True)


def fill(disk: Path, leave_bytes: int) -> Path:
    """A file taking all of the file system's free space but `leave_bytes`."""
    stat = os.statvfs(disk)
    size = stat.f_bavail * stat.f_frsize - leave_bytes
    assert size > 0
    filler = disk / "filler"
    with open(filler, "wb") as f:
        chunk = bytes(1 << 20)
        while size > 0:
            size -= f.write(chunk[: min(size, len(chunk))])
    return filler


def read_until_end(ws: Any, run_id: int, timeout_s: float
                   ) -> tuple[list[dict[str, Any]], list[protocol.Frame], float]:
    """The run's events and frames until its end event; when that end arrived (time.time)."""
    events: list[dict[str, Any]] = []
    frames: list[protocol.Frame] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        message = ws.recv(timeout=deadline - time.monotonic())
        if isinstance(message, bytes):
            frames.append(protocol.decode_frame(message))
            continue
        doc = json.loads(message)
        if doc["type"] == "event" and doc["run"] == run_id:
            events.append(doc)
            if doc["kind"] in ("finished", "stopped", "failed"):
                return events, frames, time.time()
    raise AssertionError("the run's end never came on the stream")


def csv_of(trace: np.ndarray) -> str:
    out = io.StringIO()
    write_trace_csv(out, trace)
    return out.getvalue()


def test_a_disk_that_fills_during_a_run_trips_it_and_loses_nothing_stored(
        small_disk: Path) -> None:
    with serving(small_disk / "data") as server:
        # before: a finished run, its record and its CSV
        before = {"scenario": {"name": "before", "road": {"kind": "bump"}, "duration_s": 2.0},
                  "pace": "fast"}
        first = server.post("/api/runs", json=before).json()["id"]
        wait_status(server, first, {"finished"}, timeout_s=30)
        first_run = server.get(f"/api/runs/{first}").json()
        first_csv = server.get(f"/api/runs/{first}/csv").text

        filler = fill(small_disk, HEADROOM_BYTES)
        long = dict(preset("position-sine-1hz"), name="fills the disk", duration_s=120.0)
        with server.stream() as ws:
            assert json.loads(ws.recv(timeout=5))["type"] == "hello"
            run_id = server.post("/api/runs", json={"scenario": long}).json()["id"]
            events, frames, failed_at = read_until_end(ws, run_id, timeout_s=90)
        health = server.get("/api/health").json()
        assert health["status"] == "degraded"
        (problem,) = [p for p in health["problems"] if p["part"] == "storage"]
        reason = problem["reason"]
        assert reason.startswith("storage: database or disk is full (OperationalError while ")
        since = datetime.fromisoformat(problem["since"]).timestamp()
        print(f"\nthe run ended 'failed' {failed_at - since:.3f} s after the first failed "
              "write (the store's failure time to the end event on the stream)")
        assert failed_at - since < 10.0

        # the stream: trip, the loop's e-stop, failed; the e-stop tick has the coil at zero
        assert [e["kind"] for e in events] == ["trip", "estop", "failed"]
        assert events[0]["reason"] == reason
        assert events[2]["error"] == f"{reason}; the run was stopped"
        rows = np.concatenate([f.rows() for f in frames if f.run_id == run_id])
        estop_at = events[1]["index"]
        assert len(rows) == estop_at + 1  # every tick streamed, up to the e-stop's
        assert rows[estop_at, DUTY] == 0.0 and rows[estop_at, V_COIL] == 0.0
        assert np.any(rows[:estop_at, DUTY] != 0.0)  # the coil was driven before

        # the API answers, says "failed", and refuses new runs with the reason
        run = server.get(f"/api/runs/{run_id}").json()
        assert (run["status"], run["error"]) == ("failed", f"{reason}; the run was stopped")
        assert {r["id"]: r["status"] for r in server.get("/api/runs").json()} == {
            first: "finished", run_id: "failed"}
        refused = server.post("/api/runs", json=before)
        assert refused.status_code == 503
        assert refused.json()["detail"] == (f"{reason}; no run starts until the store can "
                                            "write again")

        # space back: the owed records are written, and runs start again
        filler.unlink()
        wait_health(server, "ok", timeout_s=30)
        after = server.post("/api/runs", json=before)
        assert after.status_code == 201, after.text
        wait_status(server, after.json()["id"], {"finished"}, timeout_s=30)
        stored = server.get(f"/api/runs/{run_id}").json()
        n = stored["n_samples"]
        assert 0 < n < estop_at + 1
        offline = simulate(scenario_from_mapping(long))[0].data
        assert server.get(f"/api/runs/{run_id}/csv").text == csv_of(offline[:n])
        assert server.get(f"/api/runs/{first}").json() == first_run
        assert server.get(f"/api/runs/{first}/csv").text == first_csv
    # and after a restart of the server, as stored
    with serving(small_disk / "data") as again:
        run = again.get(f"/api/runs/{run_id}").json()
        assert (run["status"], run["error"]) == ("failed", f"{reason}; the run was stopped")
        assert [e["kind"] for e in run["events"]] == ["trip", "estop", "failed"]
        assert again.get(f"/api/runs/{first}").json() == first_run


@pytest.mark.parametrize("spare", ["true", "false"], ids=["spare", "no-spare"])
def test_a_killed_loop_process_fails_its_run_and_the_next_run_works(tmp_path: Path,
                                                                   spare: str) -> None:
    server = Server(tmp_path / "data", env={"QUARTERCAR_LOOP_SPARE": spare})
    server.start()
    try:
        health = server.get("/api/health").json()
        assert (health["status"], health["problems"]) == ("ok", [])
        pid = health["loop_pid"]
        deadline = time.monotonic() + 120  # the spare process warms up beside the first
        while spare == "true" and server.get("/api/health").json()["loop_spare"] != "ready":
            assert time.monotonic() < deadline, "the spare loop process never got ready"
            time.sleep(0.1)
        long = {"scenario": {"name": "long", "road": {"kind": "sine", "amplitude_m": 0.002,
                                                      "frequency_hz": 3.0},
                             "duration_s": 30.0}}
        run_id = server.post("/api/runs", json=long).json()["id"]
        wait_status(server, run_id, {"running"}, timeout_s=10)
        os.kill(pid, signal.SIGKILL)
        killed = time.monotonic()
        assert server.post("/api/estop").status_code == 200  # while no loop runs: harmless
        degraded = wait_health(server, "degraded", timeout_s=10)
        assert degraded["problems"][0]["part"] == "loop"
        # down, before the supervisor noticed (its 0.1 s check): "the loop process is not
        # running (killed by signal SIGKILL)", then "the loop process died (killed by …) at
        # …; restarting"; replaced (at once from a ready spare): "…; replaced by pid N"
        (problem,) = degraded["problems"]
        assert "(killed by signal SIGKILL)" in problem["reason"]
        assert problem["down"] is not problem["reason"].endswith(
            f"; replaced by pid {degraded['loop_pid']}")
        run = wait_status(server, run_id, {"failed"}, timeout_s=10)
        assert run["error"] == "the loop process died during the run (killed by signal SIGKILL)"
        short = {"scenario": {"name": "after", "duration_s": 1.0}}
        deadline = time.monotonic() + 60
        while True:
            answer = server.post("/api/runs", json=short)
            if answer.status_code == 201:
                break
            assert answer.status_code == 503, answer.text
            assert "loop process" in answer.json()["detail"]
            assert time.monotonic() < deadline, "no run could start on a new loop process"
            time.sleep(0.05)
        started = time.monotonic() - killed
        after = wait_status(server, answer.json()["id"], {"finished", "estopped", "failed"},
                            timeout_s=30)
        print(f"\n(spare {spare}) a run started {started:.2f} s after the SIGKILL and "
              f"finished {time.monotonic() - killed:.2f} s after it")
        assert after["status"] == "finished"  # no stale e-stop press inherited
        health = server.get("/api/health").json()
        assert health["loop_restarts"] == 1
        assert health["loop_pid"] not in (None, pid)
        assert health["loop_spare"] in (("starting", "ready") if spare == "true" else (None,))
        # still "degraded" for a while, saying what happened, but not down
        (problem,) = health["problems"]
        assert problem["down"] is False
        assert problem["reason"].endswith(f"; replaced by pid {health['loop_pid']}")
        # the refusals while the loop was down stored nothing
        assert [r["id"] for r in server.get("/api/runs").json()] == [after["id"], run_id]
    finally:
        server.stop()
