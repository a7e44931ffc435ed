"""The loop process (server.loopprocess) through its handle (server.worker): live = offline,
e-stop, gains, trips, a web side that is slow, stops reading or dies.

Real processes, so only the wiring is checked here: every row, equal to the offline run, and
the lower bounds that are guarantees (a realtime run of T s takes at least T s). Lateness,
latency and rates are benchmark figures (bench/estop_benchmark.py, bench/memory_benchmark.py).
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from server import loopprocess
from server.lateness import Lateness
from server.looperrors import NoRun, WorkerBusy, WorkerGone
from server.loopmessages import (
    Event,
    LoopStats,
    Message,
    Quit,
    Rows,
    RunEnded,
    RunStarted,
    SetGains,
    StartRun,
    StopRun,
)
from server.pipes import Inbox, Outbox
from server.runstatus import Pace, RunStatus
from server.worker import LoopWorker
from sim.errors import ParameterError
from sim.params import Limits, RigConfig
from sim.pid import PidGains
from sim.presets import preset
from sim.scenario import scenario_from_mapping
from sim.simulator import COLUMNS, Simulator

F_ACT = COLUMNS.index("f_act")


@pytest.fixture(scope="module")
def worker() -> Iterator[LoopWorker]:
    with LoopWorker(RigConfig()) as w:
        yield w


class Run:
    """Everything the loop sent about one run."""

    def __init__(self, run_id: int, messages: list[Message], wall_s: float) -> None:
        self.run_id = run_id
        self.messages = [m for m in messages if getattr(m, "run_id", None) == run_id]
        self.wall_s = wall_s
        self.frames = [m for m in self.messages if isinstance(m, Rows)]
        self.events = [m.event for m in self.messages if isinstance(m, Event)]
        self.stats = [m for m in self.messages if isinstance(m, LoopStats)]
        (self.started,) = [m for m in self.messages if isinstance(m, RunStarted)]
        (self.ended,) = [m for m in self.messages if isinstance(m, RunEnded)]

    @property
    def rows(self) -> np.ndarray:
        """The frames joined, after checking that their indices are contiguous from 0."""
        at = 0
        for frame in self.frames:
            assert frame.first_index == at
            assert frame.rows.dtype == np.float64 and frame.rows.shape[1] == len(COLUMNS)
            at += len(frame.rows)
        return np.concatenate([f.rows for f in self.frames])

    @property
    def final(self) -> LoopStats:
        assert self.stats[-1].final and self.stats[-1].ticks == len(self.rows)
        return self.stats[-1]


def finish(worker: LoopWorker, run_id: int, since: float, timeout_s: float = 30.0,
           before: list[Message] | None = None) -> Run:
    """Poll until the run ends."""
    messages = list(before or [])
    deadline = time.perf_counter() + timeout_s
    while not any(isinstance(m, RunEnded) and m.run_id == run_id for m in messages):
        assert time.perf_counter() < deadline, "the run did not end in time"
        messages += worker.poll(timeout_s=0.05)
    return Run(run_id, messages, time.perf_counter() - since)


def poll_until_index(worker: LoopWorker, index: int) -> list[Message]:
    """Poll until rows up to `index` have arrived; the messages so far."""
    messages: list[Message] = []
    deadline = time.perf_counter() + 10.0
    while not any(isinstance(m, Rows) and m.first_index + len(m.rows) > index
                  for m in messages):
        assert time.perf_counter() < deadline
        messages += worker.poll(timeout_s=0.05)
    return messages


def offline(scenario: dict[str, Any], rig: RigConfig | None = None) -> np.ndarray:
    return Simulator(scenario_from_mapping(scenario), rig or RigConfig()).run().data


def lateness_note(run: Run) -> str:
    s = run.final
    return (f"lateness p50 {s.lateness_p50_ms:.4f} ms, p99 {s.lateness_p99_ms:.4f} ms, "
            f"max {s.lateness_max_ms:.3f} ms, overruns {s.overruns} of {s.ticks}")


_run_ids = iter(range(1, 10_000))


def new_id() -> int:
    return next(_run_ids)


# -- pacing and equality with the offline run -------------------------------------------


def test_realtime_run_delivers_every_row_of_the_offline_run(worker: LoopWorker) -> None:
    scenario = dict(preset("bump-lqr"), duration_s=1.0)
    expected = offline(scenario)
    run_id, t = new_id(), time.perf_counter()
    worker.start_run(run_id, scenario_from_mapping(scenario), Pace.REALTIME)
    run = finish(worker, run_id, t)
    assert run.ended.status is RunStatus.FINISHED and run.ended.error is None
    assert np.array_equal(run.rows, expected, equal_nan=True)
    assert run.started.ticks == len(expected) == 1001
    assert run.started.columns == COLUMNS and run.started.rate_hz == 1000.0
    assert run.wall_s >= 1.0  # tick 1000 is due 1 s after tick 0: never before
    assert len(run.frames) >= 40  # one per 25 ms of simulated time
    assert len(run.stats) >= 4  # every 0.25 s of at least 1 s, and once at the end
    assert run.final.pace == "realtime" and run.final.rate_hz == 1000.0
    assert run.ended.metrics is not None and run.ended.metrics["peak_acc_s"] > 0
    print(lateness_note(run))


def test_live_metrics_equal_the_offline_metrics(worker: LoopWorker) -> None:
    from sim.simulator import simulate

    scenario = dict(preset("bump-lqr-actuator"), duration_s=1.5)
    run_id, t = new_id(), time.perf_counter()
    worker.start_run(run_id, scenario_from_mapping(scenario), "fast")
    run = finish(worker, run_id, t)
    _, metrics = simulate(scenario_from_mapping(scenario), RigConfig())
    assert run.ended.metrics == metrics


def test_fast_run_has_every_row_and_no_lateness(worker: LoopWorker) -> None:
    scenario = dict(preset("bump-lqr-actuator"), duration_s=3.0)
    run_id, t = new_id(), time.perf_counter()
    worker.start_run(run_id, scenario_from_mapping(scenario), "fast")
    run = finish(worker, run_id, t)
    assert np.array_equal(run.rows, offline(scenario), equal_nan=True)
    assert run.final.pace == "fast" and run.final.lateness_max_ms == 0.0  # not measured
    print(f"fast run: {run.final.achieved_hz:.0f} ticks/s")


# -- e-stop, stop, busy -----------------------------------------------------------------


def test_estop_zeroes_the_actuator_at_the_next_tick_and_ends_the_run(
        worker: LoopWorker) -> None:
    scenario = dict(preset("bump-lqr"), duration_s=2.0)  # the bump passes at 0.500-0.515 s
    run_id, t = new_id(), time.perf_counter()
    worker.start_run(run_id, scenario_from_mapping(scenario), "realtime")
    before = poll_until_index(worker, 600)
    number = worker.estop()
    run = finish(worker, run_id, t, before=before)
    rows = run.rows
    (estop,) = [e for e in run.events if e["kind"] == "estop"]
    k = estop["index"]
    assert run.ended.status is RunStatus.ESTOPPED and run.ended.trip is None
    assert len(rows) == k + 1  # the zeroed tick is the last one
    assert k > 600  # rows up to 600 had been sent before the press
    assert rows[k, F_ACT] == 0.0 and rows[k - 1, F_ACT] != 0.0
    assert estop["latency_ms"] >= 0.0
    assert worker.estop_ack() == (number, estop["latency_ms"])
    assert np.array_equal(rows, _offline_estopped(scenario, k), equal_nan=True)


def _offline_estopped(scenario: dict[str, Any], k: int) -> np.ndarray:
    sim = Simulator(scenario_from_mapping(scenario), RigConfig())
    head = sim.advance(k)
    sim.estop()
    return np.vstack([head, sim.step()])


def test_estop_with_nothing_running_is_harmless(worker: LoopWorker) -> None:
    assert worker.running_run_id is None
    worker.estop()
    worker.estop()
    scenario = dict(preset("bump-passive"), duration_s=0.6)
    run_id, t = new_id(), time.perf_counter()
    worker.start_run(run_id, scenario_from_mapping(scenario), "fast")
    run = finish(worker, run_id, t)
    assert run.ended.status is RunStatus.FINISHED  # presses before the start do not count
    assert len(run.rows) == 601


def test_start_while_running_is_busy_and_stop_ends_the_run(worker: LoopWorker) -> None:
    scenario = dict(preset("bump-lqr"), duration_s=5.0)
    run_id, t = new_id(), time.perf_counter()
    worker.start_run(run_id, scenario_from_mapping(scenario), "realtime")
    assert worker.running_run_id == run_id
    with pytest.raises(WorkerBusy, match=f"run {run_id} holds the rig"):
        worker.start_run(new_id(), scenario_from_mapping(scenario), "realtime")
    before = poll_until_index(worker, 100)
    worker.stop_run(run_id + 1)  # not this run: ignored
    worker.stop_run()
    run = finish(worker, run_id, t, before=before)
    assert run.ended.status is RunStatus.STOPPED
    rows = run.rows
    assert 100 < len(rows) < 1000
    assert np.array_equal(rows, offline(scenario)[: len(rows)], equal_nan=True)
    assert run.ended.metrics is not None
    assert worker.running_run_id is None
    with pytest.raises(NoRun):
        worker.set_gains("lqr", {"weights": "ride-heavy"})


def test_lqr_gains_act_from_their_index_and_late_requests_change_nothing(
        worker: LoopWorker) -> None:
    scenario = dict(preset("bump-lqr"), duration_s=1.0)
    run_id, t = new_id(), time.perf_counter()
    worker.start_run(run_id, scenario_from_mapping(scenario), "realtime")
    before = poll_until_index(worker, 200)
    with pytest.raises(ParameterError) as info:
        worker.set_gains("lqr", {"weights": "softest"})
    assert info.value.field == "lqr.weights"
    with pytest.raises(ParameterError, match="no skyhook controller"):
        worker.set_gains("skyhook", {"c_sky_Nspm": 100.0})
    with pytest.raises(WorkerBusy, match="nothing changed"):  # its deadline has passed
        worker.set_gains("lqr", {"weights": "road-holding"}, timeout_s=0.0)
    index = worker.set_gains("lqr", {"weights": "ride-heavy"}, run_id=run_id)
    run = finish(worker, run_id, t, before=before)
    (change,) = [e for e in run.events if e["kind"] == "gain_change"]
    assert change["index"] == index and change["loop"] == "lqr"
    sim = Simulator(scenario_from_mapping(scenario), RigConfig())
    head = sim.advance(index)
    sim.set_lqr_gain(np.array(change["gains"]["K"]))
    assert np.array_equal(run.rows, np.vstack([head, sim.run().data]), equal_nan=True)
    heavy = scenario_from_mapping(dict(scenario, controller={"kind": "lqr",
                                                             "weights": "ride-heavy"}))
    assert np.allclose(change["gains"]["K"], Simulator(heavy, RigConfig()).gain)


def test_a_bad_pace_is_refused_in_the_web_process(worker: LoopWorker) -> None:
    with pytest.raises(ParameterError, match="pace"):
        worker.start_run(new_id(), scenario_from_mapping(preset("bump-lqr")), "slow")
    assert worker.running_run_id is None


def test_commands_and_messages_pickle_as_they_are() -> None:
    scenario = scenario_from_mapping(dict(preset("bump-lqr"), duration_s=1.0))
    start = StartRun(1, 2.0, 3, scenario, Pace.REALTIME, 0.0)
    again = pickle.loads(pickle.dumps(start))
    assert again == start and again.scenario == scenario and again.pace is Pace.REALTIME
    ended = RunEnded(3, RunStatus.TRIPPED, None, None, {"limit": "force_limit_N"})
    assert pickle.loads(pickle.dumps(ended)).status is RunStatus.TRIPPED
    for command in (SetGains(4, 5.0, None, "force_pid", PidGains(1.0, 0.0, 0.0)), StopRun(None),
                    Quit()):
        assert pickle.loads(pickle.dumps(command)) == command


# -- live gains -------------------------------------------------------------------------


def test_gain_change_acts_from_the_returned_index_exactly_as_offline(
        worker: LoopWorker) -> None:
    scenario = dict(preset("force-sine-0.5hz"), duration_s=1.0)
    new = {"kp": 0.6, "ki": 60.0, "kd": 0.0}  # within what the gain gate accepts
    run_id, t = new_id(), time.perf_counter()
    worker.start_run(run_id, scenario_from_mapping(scenario), "realtime")
    before = poll_until_index(worker, 300)
    with pytest.raises(ParameterError, match=r"force_pid\.kp"):
        worker.set_gains("force_pid", {"kp": -1.0})
    with pytest.raises(ParameterError, match="no position loop"):  # from the simulator
        worker.set_gains("position_pid", {"kp": 1.0})
    with pytest.raises(NoRun):
        worker.set_gains("force_pid", new, run_id=run_id + 1)
    index = worker.set_gains("force_pid", new)
    run = finish(worker, run_id, t, before=before)
    (change,) = [e for e in run.events if e["kind"] == "gain_change"]
    assert change["index"] == index and change["loop"] == "force_pid"
    assert change["gains"]["kp"] == 0.6
    assert 300 < index < 1001
    sim = Simulator(scenario_from_mapping(scenario), RigConfig())
    head = sim.advance(index)
    assert sim.set_force_pid(PidGains(**new)) == index
    expected = np.vstack([head, sim.run().data])
    rows = run.rows
    assert np.array_equal(rows, expected, equal_nan=True)
    unchanged = offline(scenario)
    assert np.array_equal(rows[:index], unchanged[:index], equal_nan=True)
    assert not np.array_equal(rows[index + 1:], unchanged[index + 1:])  # the new kp acts


# -- limits, a slow web side, a dying web side ------------------------------------------


def test_a_limit_trip_ends_the_run_tripped_with_the_trip() -> None:
    rig = RigConfig(limits=Limits(force_limit_N=1.0))
    scenario = dict(preset("bump-lqr"), duration_s=2.0)
    with LoopWorker(rig) as w:
        run_id, t = new_id(), time.perf_counter()
        w.start_run(run_id, scenario_from_mapping(scenario), "fast")
        run = finish(w, run_id, t)
        assert run.ended.status is RunStatus.TRIPPED
        assert run.ended.trip is not None and run.ended.trip["limit"] == "force_limit_N"
        assert [e["kind"] for e in run.events] == ["trip"]
        assert np.array_equal(run.rows, offline(scenario, rig), equal_nan=True)

        # the loop process dies during a run: poll() ends that run FAILED
        w.start_run(run_id + 1, scenario_from_mapping(scenario), "realtime")
        before = poll_until_index(w, 10)
        assert w.pid is not None
        os.kill(w.pid, signal.SIGKILL)
        dead = finish(w, run_id + 1, t, before=before)
        assert dead.ended.status is RunStatus.FAILED
        assert dead.ended.error == ("the loop process died during the run (killed by signal "
                                   "SIGKILL)")
        gone = time.perf_counter() + 1.0
        while w.alive and time.perf_counter() < gone:
            time.sleep(0.01)
        assert not w.alive and w.running_run_id is None
        with pytest.raises(WorkerGone):
            w.start_run(run_id + 2, scenario_from_mapping(scenario), "fast")
    w.close()  # idempotent
    w.estop()  # still answers


def test_a_diverging_state_ends_the_run_failed_with_the_reason() -> None:
    rig = RigConfig(limits=Limits(force_limit_N=1e5, suspension_travel_limit_m=1.0))
    scenario = {"name": "runaway", "controller": {"kind": "lqr", "K": [5000, 0, 0, 0]}}
    with LoopWorker(rig) as w:
        run_id, t = new_id(), time.perf_counter()
        w.start_run(run_id, scenario_from_mapping(scenario), "fast")
        run = finish(w, run_id, t)
    assert run.ended.status is RunStatus.FAILED and run.ended.metrics is None
    assert "diverged" in str(run.ended.error)
    sim = Simulator(scenario_from_mapping(scenario), rig)
    expected = sim.advance(sim.ticks)
    assert sim.status == "diverged"
    assert np.array_equal(run.rows, expected, equal_nan=True)


def test_a_web_side_that_does_not_poll_for_2_s_loses_nothing(worker: LoopWorker) -> None:
    scenario = dict(preset("bump-lqr"), duration_s=2.5)
    run_id, t = new_id(), time.perf_counter()
    worker.start_run(run_id, scenario_from_mapping(scenario), Pace.REALTIME)
    time.sleep(2.0)  # ≈ 350 KB of rows: five times what the pipe holds
    run = finish(worker, run_id, t)
    assert run.ended.status is RunStatus.FINISHED
    assert np.array_equal(run.rows, offline(scenario), equal_nan=True)
    print(lateness_note(run))


def test_an_outbox_nobody_reads_never_blocks_and_counts_what_waits() -> None:
    read, write = multiprocessing.Pipe(duplex=False)
    out = Outbox(write)
    frame = np.ones((25, len(COLUMNS)))
    for _ in range(200):  # ≈ 900 KB: far more than the pipe holds
        out.put(frame)
        out.flush()  # returns: a full pipe leaves the rest waiting
    assert out.pending and 500_000 < out.pending_bytes < 900_000
    inbox, got = Inbox(read), []
    while out.pending or len(got) < 200:
        out.flush()
        got += inbox.read(0.1)
    assert out.pending_bytes == 0 and len(got) == 200
    assert all(np.array_equal(g, frame) for g in got)


def test_a_web_side_that_stops_reading_ends_the_run_failed_and_loses_nothing(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The loop itself, in this process, on real pipes nobody reads during the run."""
    monkeypatch.setattr(loopprocess, "MAX_BACKLOG_BYTES", 300_000)
    ctx = multiprocessing.get_context("spawn")
    cmd_read, cmd_write = ctx.Pipe(duplex=False)
    data_read, data_write = ctx.Pipe(duplex=False)
    reply_read, reply_write = ctx.Pipe(duplex=False)
    estop, running = ctx.RawArray("d", 4), ctx.RawValue("q", -1)
    out, replies = Outbox(data_write), Outbox(reply_write)
    loop = loopprocess.Loop(cmd_read, out, replies, estop, running, RigConfig(),
                            (None, None), 0.025, False, os.getppid())
    scenario = dict(preset("bump-lqr"), duration_s=10.0)  # 1.8 MB of rows
    loop.start(StartRun(1, time.perf_counter() + 10.0, 7, scenario_from_mapping(scenario),
                        Pace.FAST, 0.0))
    inbox: list[Message] = []
    data = Inbox(data_read)
    while out.pending or not any(isinstance(m, RunEnded) for m in inbox):
        out.flush()
        inbox += data.read(0.1)
    run = Run(7, inbox, 0.0)
    assert run.ended.status is RunStatus.FAILED
    assert "fell too far behind" in str(run.ended.error)
    rows = run.rows  # contiguous from 0: nothing was dropped
    assert 1000 < len(rows) < 10001 and run.final.ticks == len(rows)
    assert np.array_equal(rows, offline(scenario)[: len(rows)], equal_nan=True)
    assert running.value == -1
    for conn in (cmd_write, reply_read):
        conn.close()


HELPER = textwrap.dedent("""
    import sys, time
    from server.worker import LoopWorker
    from sim.params import RigConfig
    from sim.presets import preset
    from sim.scenario import scenario_from_mapping

    worker = LoopWorker(RigConfig())
    worker.start()
    if sys.argv[2] == "running":
        worker.start_run(1, scenario_from_mapping(dict(preset("bump-lqr"), duration_s=60.0)),
                         "realtime")
    with open(sys.argv[1], "w") as f:
        f.write(str(worker.pid))
    time.sleep(60.0)
""")


def _gone(pid: int) -> bool:
    """No such process, or a zombie no one has reaped yet (it runs no more)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] in ("Z", "X")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("state", ["running", "idle"])
def test_the_loop_process_ends_when_the_web_process_is_killed(tmp_path: Path,
                                                              state: str) -> None:
    pid_file = tmp_path / "loop.pid"
    with subprocess.Popen([sys.executable, "-c", HELPER, str(pid_file), state]) as helper:
        try:
            deadline = time.perf_counter() + 120.0
            while not pid_file.exists() or not pid_file.read_text():
                assert helper.poll() is None, "the helper failed"
                assert time.perf_counter() < deadline
                time.sleep(0.05)
            loop_pid = int(pid_file.read_text())
            assert not _gone(loop_pid)
            helper.send_signal(signal.SIGKILL)
            helper.wait()
            killed = time.perf_counter()
            while not _gone(loop_pid) and time.perf_counter() - killed < 10.0:
                time.sleep(0.01)
            assert _gone(loop_pid), "the loop process outlived the web side"
        finally:
            helper.kill()


# -- the lateness histogram -------------------------------------------------------------


def test_lateness_percentiles_within_the_bin_resolution() -> None:
    lateness = Lateness(period_s=5e-4)
    values = [i * 1e-6 for i in range(1, 1001)]  # 1 µs … 1 ms
    for v in values:
        lateness.add(v)
    assert lateness.n == 1000 and lateness.max_s == 1e-3
    assert lateness.overruns == 500  # more than one period (0.5 ms) late
    for q, exact in ((0.5, 500e-6), (0.99, 990e-6)):
        assert exact <= lateness.quantile_s(q) <= exact * 1.024
    assert lateness.quantile_s(1.0) == 1e-3  # capped at the largest value
    empty = Lateness(1e-3)
    assert empty.quantile_s(0.99) == 0.0
    empty.add(0.0)
    assert empty.quantile_s(0.5) == 0.0
