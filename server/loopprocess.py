"""The loop process: one rig, one live run at a time, tick k due at t0 + k·T.

Started by server.worker.LoopWorker ("spawn"); talks to it over three pipes and a few bytes
of shared memory (docs/design/loop-process.md):

    command pipe  (web → loop)  StartRun, SetGains, StopRun, Quit (server.loopmessages),
                                polled once per tick
    message pipe  (loop → web)  RunStarted, Rows, Event, LoopStats, RunEnded (an Outbox)
    reply pipe    (loop → web)  Reply to StartRun and SetGains (an Outbox)
    e-stop memory               [press counter, press time, acted-on counter, latency ms],
                                read once per tick (server.estoplatch)

For a run the loop builds ``Simulator(scenario, rig)``, or with a network rig (rig_url
udp://HOST:PORT) a ``server.netrun.NetworkRun`` (realtime only), and calls ``step()`` once
per tick. "realtime": sleep until SPIN_S before the deadline, then spin on
``time.perf_counter`` to it; lateness = tick start − deadline [s], an overrun a tick more
than one period T late; a late tick is computed at once and none is ever skipped, so a live
run has the same rows as ``Simulator.run()``. "fast": no waiting, lateness reported as 0.

One tick: wait for its deadline; the e-stop latch (press seen: this tick is computed with
the actuator at zero, then the run ends ESTOPPED); step; its events; the rows of a full
frame (frame_interval_s of simulated time) to the message pipe and to the run's metrics
(sim.runmetrics.MetricsAccumulator, bounded state); stats every STATS_INTERVAL_S; the pipes
flushed; then the commands that came. The loop holds at most one frame of rows; the message
pipe's backlog is bounded by server.pipes.MAX_BACKLOG_BYTES: a web side that reads nothing
until it is full ends the run FAILED (actuator at zero, every row up to then still in the
backlog, in order).

The process ends by itself within PARENT_CHECK_S when the web process dies (EOF on the
command pipe, or a new parent pid), a network rig's actuator sent to zero first.
"""

from __future__ import annotations

import contextlib
import gc
import os
import select
import signal
import time
from multiprocessing.connection import Connection
from typing import Any, TypeAlias

import numpy as np

from server.estoplatch import EstopLatch
from server.lateness import Lateness
from server.loopmessages import (
    Command,
    Event,
    LoopStats,
    Quit,
    Reply,
    Rows,
    RunEnded,
    RunStarted,
    SetGains,
    StartRun,
    StopRun,
)
from server.netrun import LinkRefusedError, NetworkRun
from server.pipes import MAX_BACKLOG_BYTES, Outbox
from server.riglink import RigLink, RigLinkError, parse_rig_url
from server.runrecord import RunRecord
from server.runstatus import Pace, RunStatus
from sim.calibration import Calibration
from sim.errors import DivergenceError, ParameterError
from sim.params import RigConfig
from sim.pid import PidGains
from sim.rigloop import MeasuredLoop, check_rig_scenario
from sim.scenario import Scenario, scenario_from_mapping
from sim.simulator import Simulator, metrics_of
from wire.realtime import set_realtime_priority

SPIN_S = 3e-4
"""Realtime: sleep until this long before a deadline, then spin [s]."""
STATS_INTERVAL_S = 0.25
PARENT_CHECK_S = 0.1
START_LEAD_S = 1e-3
"""Tick 0 is due this long after the run is built, so sending RunStarted never makes it late."""
COMMANDS_PER_TICK = 8
"""At most this many commands are taken between two ticks."""
FLAT_ROAD = {"kind": "sine", "amplitude_m": 0.0, "frequency_hz": 1.0}

SEQ, PRESS_T, ACK_SEQ, ACK_LATENCY_MS = 0, 1, 2, 3
"""Slots of the e-stop's shared memory (4 doubles): the press counter, the perf_counter time
of the last press [s], the counter value the loop last acted on, its press-to-tick latency
[ms]."""

Stepper: TypeAlias = Simulator | NetworkRun
"""What the loop steps: the simulator, or a run on a network rig."""


class ParentGoneError(Exception):
    """The web process is gone: the loop process ends."""


def loop_main(cmd: Connection, data: Connection, replies: Connection, estop: Any,
              running: Any, rig: RigConfig, rig_link: tuple[str | None, bytes | None],
              frame_interval_s: float, priority: bool, parent_pid: int) -> None:
    """Entry point of the loop process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the web process's to handle
    loop = Loop(cmd, Outbox(data), Outbox(replies), estop, running, rig, rig_link,
                frame_interval_s, priority, parent_pid)
    with contextlib.suppress(ParentGoneError, BrokenPipeError):
        loop.serve()


def wait_until(due: float) -> float:
    """Sleep until SPIN_S before `due`, spin to it; the time the tick starts [s]."""
    now = time.perf_counter()
    if due - now > SPIN_S:
        time.sleep(due - now - SPIN_S)
    while (now := time.perf_counter()) < due:
        pass
    return now


class Loop:
    """The loop process's state: its pipes, the rig, and the run it drives."""

    def __init__(self, cmd: Connection, out: Outbox, replies: Outbox, estop: Any,
                 running: Any, rig: RigConfig, rig_link: tuple[str | None, bytes | None],
                 frame_interval_s: float, priority: bool, parent_pid: int) -> None:
        self.cmd, self.out, self.replies = cmd, out, replies
        self.estop, self.running, self.rig = estop, running, rig
        # rig_url None: the simulator; udp://HOST:PORT: a network rig, with its key
        self.rig_url, self.rig_key = rig_link
        self.frame_interval_s = frame_interval_s
        self.priority = priority
        self.parent_pid = parent_pid
        self.next_parent_check = 0.0
        self.quit = False

    def serve(self) -> None:
        try:  # load the compiled code and the modules a run needs before the first run
            warm = scenario_from_mapping({"road": FLAT_ROAD, "duration_s": 0.02})
            metrics_of(Simulator(warm, self.rig).run(), warm, self.rig)
            if self.rig_url is not None:  # and the tick on measurements
                warm = scenario_from_mapping({"road": FLAT_ROAD, "duration_s": 0.02,
                                              "actuator": {"kind": "voice_coil"},
                                              "controller": {"kind": "lqr"}})
                measured = MeasuredLoop(warm, self.rig)
                measured.step_measured(np.zeros(5))
                measured.step_measured(None)
                measured.road_setpoint(0)
        except Exception as exc:
            self.reply(0, "error", f"the loop could not start: {type(exc).__name__}: {exc}")
            return
        gc.freeze()  # what is alive now is never scanned again: shorter collections
        self.reply(0, "ok", os.getpid())
        while not self.quit:
            boxes = [b.fd for b in (self.out, self.replies) if b.pending]
            select.select([self.cmd], boxes, [], PARENT_CHECK_S)
            self.out.flush()
            self.replies.flush()
            self.check_parent()
            command = self.next_command()
            if isinstance(command, Quit):
                return
            if isinstance(command, StartRun):
                self.start(command)
            elif isinstance(command, SetGains):
                self.reply(command.request_id, "norun", "no run is going")

    def reply(self, request_id: int, status: str, value: Any) -> None:
        self.replies.put(Reply(request_id, status, value))
        self.replies.flush()

    def next_command(self) -> Command | None:
        if not self.cmd.poll(0):
            return None
        try:
            command: Command = self.cmd.recv()
        except EOFError:
            raise ParentGoneError from None
        return command

    def check_parent(self) -> None:
        now = time.perf_counter()
        if now >= self.next_parent_check:
            if os.getppid() != self.parent_pid:
                raise ParentGoneError
            self.next_parent_check = now + PARENT_CHECK_S

    def start(self, command: StartRun) -> None:
        request_id, run_id, pace = command.request_id, command.run_id, command.pace
        if time.perf_counter() > command.deadline_s:
            self.reply(request_id, "expired", "the start request came too late")
            return
        try:
            sim = self.build(command.scenario, pace)
        except ParameterError as exc:
            self.reply(request_id, "parameter", (exc.field, exc.detail))
            return
        except RigLinkError as exc:
            self.reply(request_id, "rig", str(exc))
            return
        except LinkRefusedError as exc:
            self.reply(request_id, "refused", str(exc))
            return
        except Exception as exc:  # e.g. an LQR design that fails on this rig
            self.reply(request_id, "error", f"{type(exc).__name__}: {exc}")
            return
        self.running.value = run_id
        self.reply(request_id, "ok", None)
        rt = self.priority and pace is Pace.REALTIME and set_realtime_priority(True)
        try:
            self.drive(run_id, command.scenario, sim, pace, EstopLatch(command.estop_seq), rt)
        except (ParentGoneError, BrokenPipeError):
            sim.estop()  # a real rig's actuator goes to zero; nobody is left to tell
            raise
        except Exception as exc:  # a bug must not take the loop down: the run fails
            self.out.put(RunEnded(run_id, RunStatus.FAILED, None,
                                  f"{type(exc).__name__}: {exc}", None))
            self.out.flush()
        finally:
            self.running.value = -1
            if rt:
                set_realtime_priority(False)
            if isinstance(sim, NetworkRun):
                sim.finish()

    def build(self, scenario: Scenario, pace: Pace) -> Stepper:
        """The simulator, or a run on the network rig (handshake done, first sample held)."""
        if self.rig_url is None:
            return Simulator(scenario, self.rig)
        if pace is not Pace.REALTIME:
            raise ParameterError("pace", "a network rig runs in real time: use realtime")
        check_rig_scenario(scenario)
        host, port = parse_rig_url(self.rig_url)
        assert self.rig_key is not None  # LoopWorker refuses a network rig without its key
        link = RigLink(host, port, Calibration.of(self.rig.sensors),
                       round(self.rig.link.agent_watchdog_ms), self.rig_key)
        try:
            return NetworkRun(scenario, self.rig, link)
        except BaseException:
            link.close()
            raise

    def drive(self, run_id: int, scenario: Scenario, sim: Stepper, pace: Pace,
              latch: EstopLatch, rt: bool) -> None:
        """Tick by tick until the run ends; then the last rows, the final stats, RunEnded."""
        period, realtime = sim.period, pace is Pace.REALTIME
        frame = max(1, round(self.frame_interval_s / period))
        record = RunRecord(scenario, self.rig, sim.columns, frame)
        lateness = Lateness(period)
        t0 = time.perf_counter() + START_LEAD_S
        self.out.put(RunStarted(run_id, sim.ticks, scenario.control_rate_hz, sim.columns,
                                str(pace), t0))
        self.out.flush()
        sent_events = k = 0
        # a network run's first stats at once: its link's measured delay (server.rig gates
        # live gains with it)
        next_stats = t0 + (0.0 if isinstance(sim, NetworkRun) else STATS_INTERVAL_S)
        ending: RunStatus | None = None
        error: str | None = None
        while not sim.done and ending is None:
            due = t0 + k * period
            start = wait_until(due) if realtime else time.perf_counter()
            if realtime:
                lateness.add(start - due)
            if (press := latch.check(self.estop[SEQ], self.estop[PRESS_T], start)) is not None:
                sim.estop()
                latency_ms = press.latency_s * 1e3
                sim.events[-1]["latency_ms"] = latency_ms
                self.estop[ACK_LATENCY_MS] = latency_ms  # the latency first, then its number
                self.estop[ACK_SEQ] = press.seq
                ending = RunStatus.ESTOPPED
            row = sim.step()
            if len(row) == 0:  # the network rig failed the run before this tick
                sent_events = self.send_events(run_id, sim, sent_events)
                break
            k += 1
            sent_events = self.send_events(run_id, sim, sent_events)
            if (full := record.add(row)) is not None:
                self.out.put(Rows(run_id, full[0], full[1]))
            if start >= next_stats:
                self.out.put(self.stats(run_id, pace, scenario, lateness, k, t0, start, rt,
                                        False, sim))
                next_stats = start + STATS_INTERVAL_S
            self.out.flush()
            if ending is None and self.out.pending_bytes > MAX_BACKLOG_BYTES:
                ending, error = RunStatus.FAILED, self.behind_text(k)
            if ending is None:
                ending = self.tick_commands(run_id, sim)
                sent_events = self.send_events(run_id, sim, sent_events)
        latch.end()
        end = time.perf_counter()
        if (rest := record.rest()) is not None:
            self.out.put(Rows(run_id, rest[0], rest[1]))
        if isinstance(sim, NetworkRun):  # what the link lost and how long it took, in the run
            self.out.put(Event(run_id, {"kind": "link", "index": k, "t": k * period,
                                        **sim.link_summary()}))
        self.out.put(self.stats(run_id, pace, scenario, lateness, k, t0, end, rt, True, sim))
        self.out.flush()
        self.out.put(self.ending(run_id, sim, record, ending, error))
        self.out.flush()

    @staticmethod
    def behind_text(k: int) -> str:
        return (f"the web process fell too far behind: {MAX_BACKLOG_BYTES / 2**20:g} MiB of "
                f"messages were waiting for it, so the run was ended after tick {k} (the "
                "actuator at zero); every row up to it is kept")

    def send_events(self, run_id: int, sim: Stepper, sent: int) -> int:
        for event in sim.events[sent:]:
            self.out.put(Event(run_id, dict(event)))
        return len(sim.events)

    def tick_commands(self, run_id: int, sim: Stepper) -> RunStatus | None:
        """Commands that came during the tick; STOPPED if the run is to end now."""
        self.check_parent()
        for _ in range(COMMANDS_PER_TICK):
            command = self.next_command()
            if command is None:
                return None
            if isinstance(command, Quit):
                self.quit = True
                return RunStatus.STOPPED
            if isinstance(command, StopRun) and command.run_id in (None, run_id):
                return RunStatus.STOPPED
            if isinstance(command, StartRun):
                self.reply(command.request_id, "busy", f"run {run_id} holds the rig")
            elif isinstance(command, SetGains):
                self.gains(run_id, sim, command)
        return None

    def gains(self, run_id: int, sim: Stepper, command: SetGains) -> None:
        request_id, target, payload = command.request_id, command.run_id, command.payload
        if target not in (None, run_id):
            self.reply(request_id, "norun", f"run {target} is not running (run {run_id} is)")
            return
        if time.perf_counter() > command.deadline_s:
            self.reply(request_id, "expired", "the gains came too late; nothing changed")
            return
        try:
            if command.loop == "force_pid" and isinstance(payload, PidGains):
                index = sim.set_force_pid(payload)
            elif command.loop == "position_pid" and isinstance(payload, PidGains):
                index = sim.set_position_pid(payload)
            elif command.loop == "lqr" and isinstance(payload, tuple):
                index = sim.set_lqr_gain(np.asarray(payload, dtype=float))
            elif command.loop == "skyhook" and isinstance(payload, float):
                index = sim.set_skyhook(payload)
            else:
                self.reply(request_id, "error", f"gains for {command.loop!r} of the wrong "
                           f"kind: {type(payload).__name__}")
                return
        except ParameterError as exc:
            self.reply(request_id, "parameter", (exc.field, exc.detail))
            return
        self.reply(request_id, "ok", index)

    @staticmethod
    def stats(run_id: int, pace: Pace, scenario: Scenario, lateness: Lateness, ticks: int,
              t0: float, now: float, rt: bool, final: bool, sim: Stepper) -> LoopStats:
        ms = 1e3
        return LoopStats(
            run_id, str(pace), scenario.control_rate_hz, ticks, lateness.quantile_s(0.5) * ms,
            lateness.quantile_s(0.99) * ms, lateness.max_s * ms, lateness.overruns,
            ticks / (now - t0) if now > t0 else 0.0, rt, final,
            sim.link_summary() if isinstance(sim, NetworkRun) else None)

    def ending(self, run_id: int, sim: Stepper, record: RunRecord, ending: RunStatus | None,
               error: str | None) -> RunEnded:
        """How the run ended, with the metrics of every row it made."""
        if sim.status == "diverged" and isinstance(sim, Simulator):
            try:
                sim.run()  # no rows left: raises the run's DivergenceError
            except DivergenceError as exc:
                return RunEnded(run_id, RunStatus.FAILED, None, str(exc), None)
        status = status_of(sim.status, ending)
        failure = sim.failure if isinstance(sim, NetworkRun) else None
        error = failure or error
        try:
            metrics = record.metrics(sim.airborne_s)
        except (ValueError, ArithmeticError) as exc:
            metrics, error = None, error or f"metrics: {exc}"
        return RunEnded(run_id, status, metrics, error, sim.trip)


def status_of(sim_status: str, ending: RunStatus | None) -> RunStatus:
    """A run's final status from its stepper's status ("finished", "tripped", "estopped",
    "failed", "running", ...) and how the loop ended it (None: the stepper did)."""
    if sim_status == "failed":
        return RunStatus.FAILED
    if sim_status == "tripped":
        return RunStatus.TRIPPED
    if sim_status == "estopped" or ending is RunStatus.ESTOPPED:
        return RunStatus.ESTOPPED
    if sim_status == "finished":
        return RunStatus.FINISHED
    return ending if ending is not None else RunStatus.STOPPED
