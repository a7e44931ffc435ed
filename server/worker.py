"""The rig loop: a dedicated process that owns time, and its handle in the web process.

    web process                                   loop process ("spawn")
    LoopWorker.start_run / set_gains / stop_run --commands pipe-->  polled once per tick
    LoopWorker.estop  -- shared memory counter ------------------>  read once per tick
    LoopWorker.poll   <--messages pipe (non-blocking writes)-----  RunStarted, Rows, Event,
                                                                    LoopStats, RunEnded

One rig, one live run at a time. For a run the loop builds ``Simulator(scenario, rig)`` and
calls ``step()`` once per control tick; tick k is due at t0 + k·T. With a network rig
(``rig_url`` udp://HOST:PORT) it builds ``server.netrun.NetworkRun`` instead: the same
``step()`` and live changes, on the measurements of the rig's agent (one UDP command out and
one sample in per tick, docs/rig-protocol.md); such runs are realtime only. "realtime": sleep
(coarse) until SPIN_S before the deadline, then spin on ``time.perf_counter`` to it.
Lateness is how far a tick started after its deadline; a tick more than one period late is
an overrun. A late tick is computed at once: after a stall the loop catches up tick by tick
and never skips one, so a live run has the same rows as the offline ``Simulator.run()``.
"fast": no waiting; lateness is not meaningful and is reported as 0.

Why a process: a loop thread in the web process is held back by the GIL (measured with
prototypes: lateness p99 2.1-2.7 ms with 50 stream clients); asyncio's timer misses 12 % of
1 kHz ticks by over 1 ms. The loop process shares nothing with the web side but three pipes
and a few bytes of shared memory, and it ends by itself within PARENT_CHECK_S when the web
process dies (EOF on the command pipe, or a new parent pid). A process alone is not enough
when the web side keeps a core busy: the kernel then wakes the loop late (5 s runs on the
2-vCPU development VM with four JSON-encoding threads in the web process: lateness p99
2.2-3.8 ms, 4-7 % overruns). So a realtime run asks for SCHED_FIFO at RT_PRIORITY where the
OS permits it (Linux, root or CAP_SYS_NICE, two cores or more; elsewhere it runs at the
normal priority and says so in LoopStats.realtime_priority): same load, p99 1-18 µs, no or
few overruns; a quiet web side, p99 3-29 µs, max 0.4-6 ms (the VM's own stalls, which no
priority avoids). The loop sleeps through about 70 % of each 1 ms period, so it takes about
a third of one core; fast runs keep the normal priority.

Transport, loop → web: a pipe whose write end is non-blocking, frames of an 8-byte length and
a pickle, and a backlog in the loop process for what the pipe cannot take now, retried at
every tick (`server.pipes.Outbox`). Measured with a 5 s realtime prototype loop at 1 kHz,
40 frames/s, five alternating runs each, the web side reading only after 2.5 s:
- ``Connection.send`` blocks once the 64 KiB pipe is full: lateness p99 1244 ms. Ruled out.
- ``multiprocessing.Queue.put`` never blocks, but its feeder thread takes the loop process's
  GIL: the send step of a tick took up to 2.6-3.3 ms in 3 runs of 5 (GIL hand-over).
- non-blocking pipe + backlog: no thread, no GIL hand-over; the send step took at most
  0.18-0.32 ms (a full catch-up write, here capped at server.pipes.FLUSH_BYTES per tick).
The backlog is unbounded but never larger than the run's rows, which the loop keeps anyway
for the final metrics; a web side that stops reading delays nothing and loses nothing.
Replies to requests (start, gains) use a second pipe of the same kind, so `poll()` and a
request never read each other's messages. Messages are read with `poll()`; the fd transport
needs POSIX (Linux, macOS).

Supervision (server/supervisor.py, docs/safety.md "Loop supervision"): `restart()` replaces
a dead loop process, taking the spare that `launch_spare()` keeps warming at SCHED_IDLE when
there is one; what the dead process sent is still returned by `poll()`, its run ended
"failed" with the signal or exit code. The e-stop counter and `_running` are the worker's,
shared with every process it starts.

E-stop: `estop()` bumps a counter in shared memory; the loop compares it with the value
`start_run` saw, once per tick, right before stepping: that tick is computed with the
actuator at zero (``Simulator.estop()``), then the run ends "estopped". No queue, no lock
and no reply lies between the press and the actuator. The press carries its time (the
request's arrival, ``time.perf_counter()``); the loop's "latency_ms" is that tick's start
minus it, and the loop writes the counter value it acted on and that latency back to the
same shared memory (`estop_ack`), so the web side can tell the presser without a message.

Requests (`start_run`, `set_gains`) carry a deadline on the shared monotonic clock; the loop
refuses one that comes after it, so a caller that timed out knows nothing changed. Gains are
validated (and an LQR K designed) in the web process; the loop applies them between two
ticks, bumplessly (sim.pid), and they act from the index it returns.

Messages (frozen dataclasses, picklable), in the order the loop sent them:
- RunStarted(run_id, ticks, rate_hz, columns, pace, t0_s): t0_s is when tick 0 is due, on
  ``time.perf_counter()`` (the host's monotonic clock, the same in every process).
- Rows(run_id, first_index, rows): float64 (n, len(COLUMNS)), one frame per frame_interval_s
  of simulated time and the rest at the end; frames are contiguous in index.
- Event(run_id, event): a dict as ``Simulator.events`` gives it, with "kind" and "index"
  ("gain_change", "estop" with the press-to-tick "latency_ms", "trip"). An event is sent
  before the Rows that hold its index. The end of a run is RunEnded, not an Event.
- LoopStats(run_id, pace, rate_hz, ticks, lateness_p50_ms, lateness_p99_ms, lateness_max_ms,
  overruns, achieved_hz, realtime_priority, final, link): over the whole run so far, every
  STATS_INTERVAL_S of wall time (a network run's first at its first tick) and once at the
  end (final=True). rate_hz is the control rate, achieved_hz ticks per wall second;
  lateness is 0 in a fast run. link: a network run's link figures
  (server.netrun.NetworkRun.link_summary), else None.
- RunEnded(run_id, status, metrics, error, trip): status finished | stopped | estopped (an
  e-stop, or a limit trip with its trip dict) | failed (a diverging state, or the loop
  process died: error says which). metrics are SPEC 5.2 over every recorded row (None when
  failed).
"""

from __future__ import annotations

import contextlib
import gc
import multiprocessing
import os
import select
import signal
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from multiprocessing.connection import Connection
from multiprocessing.context import SpawnProcess
from typing import Any, TypeAlias

import numpy as np

from server.lateness import Lateness
from server.netrun import LinkRefusedError, NetworkRun
from server.pipes import Inbox, Outbox
from server.riglink import RigLink, RigLinkError, parse_rig_url
from sim import validate
from sim.calibration import Calibration
from sim.controller import controller_from_mapping
from sim.errors import DivergenceError, ParameterError
from sim.params import RigConfig
from sim.pid import PidGains
from sim.rigloop import MeasuredLoop, check_rig_scenario
from sim.scenario import Scenario, scenario_from_mapping
from sim.simulator import Simulator, Trace, metrics_of
from wire.realtime import set_realtime_priority

PACES = ("realtime", "fast")
GAIN_LOOPS = ("force_pid", "position_pid", "lqr", "skyhook")
SPIN_S = 3e-4
"""Realtime: sleep until this long before a deadline, then spin (sleep overshoots by 0.1-0.2 ms
at p99 on the development VM)."""
STATS_INTERVAL_S = 0.25
PARENT_CHECK_S = 0.1
START_LEAD_S = 1e-3
"""Tick 0 is due this long after the run is built, so sending RunStarted never makes it late."""
REPLY_GRACE_S = 0.2
DRAIN_S = 2.0
FLAT_ROAD = {"kind": "sine", "amplitude_m": 0.0, "frequency_hz": 1.0}

_SEQ, _PRESS_T, _ACK_SEQ, _ACK_LATENCY_MS = 0, 1, 2, 3
"""Slots of the e-stop's shared memory: the press counter, the perf_counter time of the last
press, the counter value the loop last acted on and its press-to-tick latency in ms."""


class WorkerError(RuntimeError):
    """The loop could not do what was asked."""


class WorkerBusy(WorkerError):  # noqa: N818 (the names the web side uses)
    """Another run holds the rig, or the loop did not answer in time (nothing was changed)."""


class NoRun(WorkerError):  # noqa: N818 (the names the web side uses)
    """No run is going (or not the one named)."""


class RigUnavailable(WorkerError):  # noqa: N818 (the names the web side uses)
    """The network rig does not answer, or its channels do not fit the rig file."""


class RigRefused(WorkerError):  # noqa: N818 (the names the web side uses)
    """The network rig's link is too slow for this test: the gate, with the measured delay,
    or link.max_rtt_ms refused it (server.netrun); nothing was driven."""


class WorkerGone(WorkerError):  # noqa: N818 (the names the web side uses)
    """The loop process is not running."""


@dataclass(frozen=True)
class RunStarted:
    """A run began; tick 0 is due at t0_s (time.perf_counter())."""

    run_id: int
    ticks: int
    rate_hz: float
    columns: tuple[str, ...]
    pace: str
    t0_s: float


@dataclass(frozen=True, eq=False)
class Rows:
    """Trace rows first_index … first_index + len(rows) − 1, columns COLUMNS."""

    run_id: int
    first_index: int
    rows: np.ndarray


@dataclass(frozen=True)
class Event:
    """A run event: {"kind", "index", "t", …} as Simulator.events has it."""

    run_id: int
    event: dict[str, Any]


@dataclass(frozen=True)
class LoopStats:
    """Loop timing over the run so far (module docstring)."""

    run_id: int
    pace: str
    rate_hz: float
    ticks: int
    lateness_p50_ms: float
    lateness_p99_ms: float
    lateness_max_ms: float
    overruns: int
    achieved_hz: float
    realtime_priority: bool
    final: bool
    link: dict[str, Any] | None = None


@dataclass(frozen=True)
class RunEnded:
    """The run is over: its status, metrics (SPEC 5.2), error text and trip."""

    run_id: int
    status: str
    metrics: dict[str, float] | None
    error: str | None
    trip: dict[str, Any] | None


Message: TypeAlias = RunStarted | Rows | Event | LoopStats | RunEnded
Stepper: TypeAlias = Simulator | NetworkRun
"""What the loop steps: the simulator, or a run on a network rig."""


# -- the web side ---------------------------------------------------------------------------


class LoopWorker:
    """The handle of the loop process. Thread-safe; `estop` never waits for anything."""

    def __init__(self, rig: RigConfig, *, frame_interval_s: float = 0.025,
                 realtime_priority: bool = True, rig_url: str | None = None,
                 rig_key: bytes | None = None) -> None:
        self.rig = rig
        self.rig_url = rig_url  # None: the simulator; udp://HOST:PORT: a network rig
        if rig_url is not None and rig_key is None:
            raise ValueError("a network rig needs its rig key (server.rigkey)")
        self.rig_key = rig_key  # the link's shared key (docs/rig-protocol.md §Key)
        self.realtime_priority = realtime_priority
        self.frame_interval_s = validate.number("frame_interval_s", frame_interval_s, 1e-3, 1.0)
        ctx = multiprocessing.get_context("spawn")
        self._ctx = ctx
        self._estop = ctx.RawArray("d", 4)
        self._running = ctx.RawValue("q", -1)
        self._process: SpawnProcess | None = None
        self._cmd: Connection | None = None
        self._data: Inbox | None = None
        self._replies: Inbox | None = None
        self._closed = False
        self._request_id = 0
        self._open_run: int | None = None  # RunStarted seen by poll(), RunEnded not yet
        self._carry: list[Message] = []  # a replaced process's last messages, for poll()
        self._spare: _Spare | None = None  # a warm process for restart (launch_spare)
        self._spare_lock = threading.Lock()  # self._spare and its replies; held briefly
        self._send_lock = threading.Lock()
        self._request_lock = threading.Lock()
        self._poll_lock = threading.Lock()
        self._estop_lock = threading.Lock()
        self._life_lock = threading.RLock()  # start and close

    def __enter__(self) -> LoopWorker:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self, timeout_s: float = 300.0) -> None:
        """Spawn the loop process and wait until it is ready (the first start on a machine
        compiles the simulator: tens of seconds)."""
        with self._life_lock:
            if self._closed:
                raise WorkerGone("this worker is closed")
            if self._process is None:
                try:
                    self._spawn(timeout_s)
                except WorkerError:
                    self.close()
                    raise

    def restart(self, timeout_s: float = 120.0) -> None:
        """Replace the loop process (killed first if it still runs) by the spare process
        (`launch_spare`) or a new one, and wait until it is ready. What the old process sent
        is still returned by the next `poll()`, and a run it was driving ends there "failed"
        with its exit code or signal. The e-stop counter is kept: a run on the new process
        compares against its value at the run's start. WorkerGone if the worker is closed or
        the new process does not come up (then no process runs; call restart again)."""
        with self._life_lock:
            if self._closed:
                raise WorkerGone("this worker is closed")
            old = self._process
            if old is not None:
                if old.is_alive():
                    old.kill()
                old.join()
                with self._poll_lock:  # what it sent, and the end of its run, for poll()
                    self._carry += self._take(0.0, draining=True)
                self._process = None
                old.close()
            self._close_pipes()
            self._running.value = -1
            spare = self._take_spare()
            if spare is not None and (spare.failed or not spare.process.is_alive()):
                _discard(spare)
                spare = None
            self._spawn(timeout_s, spare)

    def launch_spare(self) -> None:
        """Start a spare loop process in the background, if none is there or it died; it
        warms up (imports, compiled code) while the current one runs, and `restart` takes it
        instead of spawning a new one: a replacement in well under a second instead of the
        seconds a spawn takes. Returns at once."""
        with self._life_lock:
            if self._closed or self._process is None:
                return
            if self.has_spare:
                return
            dead = self._take_spare()
            if dead is not None:
                _discard(dead)
            spare = self._launch()
            # it warms up only on CPU time nobody else wants: never at the live rig's cost
            _set_idle_priority(spare.process.pid, True)
            with self._spare_lock:
                self._spare = spare

    def _take_spare(self) -> _Spare | None:
        """The spare, no longer the worker's: nobody else reads its pipes from now on."""
        with self._spare_lock:
            spare, self._spare = self._spare, None
        return spare

    @property
    def has_spare(self) -> bool:
        """Whether a spare process is there (ready or still warming up)."""
        with self._spare_lock:
            spare = self._spare
            return spare is not None and not spare.failed and spare.process.is_alive()

    @property
    def spare_pid(self) -> int | None:
        with self._spare_lock:
            spare = self._spare
            return None if spare is None else spare.process.pid

    @property
    def spare_ready(self) -> bool:
        """Whether a spare process is there and ready: a restart now takes no time. Never
        waits (it may be asked on the event loop), never kills anything."""
        with self._spare_lock:
            spare = self._spare
            if spare is None or not spare.process.is_alive():
                return False
            if not spare.ready:
                for request_id, status, _ in spare.replies.read(0.0):
                    if request_id == 0:
                        spare.ready = status == "ok"
                        spare.failed = status != "ok"  # launch_spare replaces it
            return spare.ready

    def _launch(self) -> _Spare:
        cmd_read, cmd_write = self._ctx.Pipe(duplex=False)
        data_read, data_write = self._ctx.Pipe(duplex=False)
        reply_read, reply_write = self._ctx.Pipe(duplex=False)
        process = self._ctx.Process(
            target=_loop_main, name="quartercar-loop", daemon=True,
            args=(cmd_read, data_write, reply_write, self._estop, self._running, self.rig,
                  (self.rig_url, self.rig_key), self.frame_interval_s, self.realtime_priority,
                  os.getpid()),
        )
        process.start()
        for end in (cmd_read, data_write, reply_write):
            end.close()
        return _Spare(process, cmd_write, Inbox(data_read), Inbox(reply_read))

    def _spawn(self, timeout_s: float, spare: _Spare | None = None) -> None:
        """Make `spare` (or a new process) the loop process and wait until it is ready."""
        spare = spare if spare is not None else self._launch()
        process = spare.process
        _set_idle_priority(process.pid, False)  # a spare (if it is one) now runs as any
        self._process, self._cmd = process, spare.cmd
        self._data, self._replies = spare.data, spare.replies
        try:
            if not spare.ready:
                self._await_reply(0, time.perf_counter() + timeout_s)
        except WorkerError as exc:
            process.kill()
            process.join()
            self._process = None
            process.close()
            self._close_pipes()
            if isinstance(exc, WorkerBusy):
                raise WorkerGone(f"the loop process was not ready within {timeout_s:g} s") \
                    from None
            raise

    @property
    def pid(self) -> int | None:
        """The loop process's pid (None before start and after close)."""
        return None if self._process is None or self._closed else self._process.pid

    @property
    def alive(self) -> bool:
        return self._process is not None and not self._closed and self._process.is_alive()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def exit_reason(self) -> str | None:
        """How the loop process ended ("killed by signal SIGKILL", "exit code 1"); None while
        it runs or before it started."""
        process = self._process
        if process is None or self._closed:
            return None
        with contextlib.suppress(ValueError):  # closed meanwhile by restart
            code = process.exitcode
            if code is None:
                return None
            return _describe_exit(code)
        return None

    @property
    def running_run_id(self) -> int | None:
        """The run the loop is driving now, as the loop sees it (its RunEnded may still be on
        its way to poll())."""
        run_id = int(self._running.value)
        return run_id if run_id >= 0 and self.alive else None

    def start_run(self, run_id: int, scenario: Mapping[str, Any], pace: str,
                  timeout_s: float = 10.0) -> None:
        """Start a run; ParameterError for a bad scenario or pace, WorkerBusy if a run is
        going. An e-stop pressed from now on stops it."""
        validate.choice("pace", pace, PACES)
        seq = self._estop[_SEQ]
        self._request(("start", int(run_id), dict(scenario), pace, seq), timeout_s)

    def stop_run(self, run_id: int | None = None) -> None:
        """End the run (or only run_id): RunEnded "stopped" follows. Harmless with no run."""
        self._send(("stop", run_id))

    def estop(self, pressed_at: float | None = None) -> int:
        """Actuator to zero within one tick: the loop reads this counter at every tick. Works
        with no run (then nothing happens) and with a dead or busy loop. `pressed_at` is the
        press's time on ``time.perf_counter()`` (default: now); returns the press's number
        for `estop_ack`."""
        with self._estop_lock:
            self._estop[_PRESS_T] = time.perf_counter() if pressed_at is None else pressed_at
            self._estop[_SEQ] += 1.0
            return int(self._estop[_SEQ])

    def estop_ack(self) -> tuple[int, float]:
        """(the press number the loop last acted on, its press-to-tick latency in ms); the
        press `estop` returned has reached the loop once the first is at least it."""
        return int(self._estop[_ACK_SEQ]), float(self._estop[_ACK_LATENCY_MS])

    def set_gains(self, loop: str, gains: Mapping[str, Any], timeout_s: float = 1.0, *,
                  run_id: int | None = None) -> int:
        """New gains of the running test, bumpless, from the next tick; the tick index from
        which they act. ParameterError (bad gains, or the test has no such loop), NoRun, or
        WorkerBusy if the loop did not answer within timeout_s (then nothing changed)."""
        validate.choice("loop", loop, GAIN_LOOPS)
        payload = _gain_payload(loop, gains, self.rig)
        return int(self._request(("gains", run_id, loop, payload), timeout_s))

    def poll(self, timeout_s: float = 0.0) -> list[Message]:
        """The loop's messages since the last call, in order, waiting up to timeout_s for the
        first. If the loop process died during a run, that run ends "failed" here."""
        with self._poll_lock:
            carried, self._carry = self._carry, []
            if carried:
                return carried
            return self._take(timeout_s)

    def _take(self, timeout_s: float, *, draining: bool = False) -> list[Message]:
        """poll()'s work, with the poll lock held; `draining`: the process is dead, read
        everything it sent."""
        if self._data is None:
            return []
        messages: list[Message] = []
        give_up = time.perf_counter() + DRAIN_S
        while True:
            messages += self._data.read(timeout_s)
            if not draining or self._data.eof or time.perf_counter() > give_up:
                break
        for m in messages:
            if isinstance(m, RunStarted):
                self._open_run = m.run_id
            elif isinstance(m, RunEnded) and m.run_id == self._open_run:
                self._open_run = None
        if self._data.eof and self._open_run is not None:
            code = None
            if self._process is not None:
                self._process.join(1.0)  # its exit code: it is dead, this is quick
                code = self._process.exitcode
            why = "the loop process died during the run" + (
                f" ({_describe_exit(code)})" if code is not None else "")
            messages.append(RunEnded(self._open_run, "failed", None, why, None))
            self._open_run = None
        return messages

    def close(self) -> None:
        """Stop a run if any (it ends "stopped"), end the process and join it. Idempotent."""
        with self._life_lock:
            if self._closed:
                return
            self._closed = True
            spare = self._take_spare()
            if spare is not None:
                _discard(spare)
            process = self._process
            if process is not None:
                with contextlib.suppress(WorkerGone):
                    self._send(("quit",))
                process.join(5.0)
                if process.is_alive():
                    process.kill()
                    process.join()
                process.close()
            self._close_pipes()

    def _close_pipes(self) -> None:
        with self._send_lock, self._request_lock, self._poll_lock:
            for box in (self._data, self._replies):
                if box is not None:
                    box.conn.close()
            if self._cmd is not None:
                self._cmd.close()
            self._cmd = self._data = self._replies = None

    # -- requests -------------------------------------------------------------------------

    def _send(self, command: tuple[Any, ...]) -> None:
        with self._send_lock:
            if self._cmd is None or (self._closed and command[0] != "quit"):
                raise WorkerGone("the loop worker is not started or closed")
            try:
                self._cmd.send(command)
            except OSError as exc:
                raise WorkerGone(f"the loop process is gone: {exc}") from exc

    def _request(self, command: tuple[Any, ...], timeout_s: float) -> Any:
        """Send a command that the loop answers; the loop refuses it after its deadline."""
        with self._request_lock:
            self._request_id += 1
            deadline = time.perf_counter() + timeout_s
            self._send((command[0], self._request_id, deadline, *command[1:]))
            return self._await_reply(self._request_id, deadline)

    def _await_reply(self, request_id: int, deadline: float) -> Any:
        replies = self._replies
        if replies is None:
            raise WorkerGone("the loop worker is not started")
        while True:
            remaining = deadline + REPLY_GRACE_S - time.perf_counter()
            for req, status, value in replies.read(max(0.0, remaining)):
                if req == request_id:
                    return _answer(status, value)
            if replies.eof:
                raise WorkerGone("the loop process is gone")
            if remaining <= 0:
                raise WorkerBusy("the loop did not answer in time; nothing was changed")


@dataclass(eq=False)
class _Spare:
    """A loop process and the web side's ends of its pipes."""

    process: SpawnProcess
    cmd: Connection
    data: Inbox
    replies: Inbox
    ready: bool = False  # its "ready" reply was read
    failed: bool = False  # its reply said it could not start


def _set_idle_priority(pid: int | None, on: bool) -> None:
    """SCHED_IDLE (on) or the normal policy (off) for every thread of process `pid`, where
    Linux permits it (an unprivileged process may go back from SCHED_IDLE to SCHED_OTHER at
    nice 0 since Linux 2.6.39); elsewhere nothing."""
    if pid is None or not hasattr(os, "SCHED_IDLE"):
        return
    policy = os.SCHED_IDLE if on else os.SCHED_OTHER
    try:
        threads = [int(tid) for tid in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        threads = [pid]
    for tid in threads:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(tid, policy, os.sched_param(0))


def _discard(spare: _Spare) -> None:
    """End a spare process and close its pipes. It is killed: it never drove a run, holds
    nothing but its pipes, and may still be warming up at SCHED_IDLE (a polite "quit" could
    wait for CPU time that never comes)."""
    spare.process.kill()
    spare.process.join()
    spare.process.close()
    for conn in (spare.cmd, spare.data.conn, spare.replies.conn):
        conn.close()


def _describe_exit(code: int) -> str:
    """A process's exit code as words: "exit code 1", "killed by signal SIGKILL"."""
    if code >= 0:
        return f"exit code {code}"
    try:
        return f"killed by signal {signal.Signals(-code).name}"
    except ValueError:
        return f"killed by signal {-code}"


def _link_summary(run: NetworkRun) -> dict[str, Any]:
    return run.link_summary()


def _answer(status: str, value: Any) -> Any:
    if status == "ok":
        return value
    if status == "parameter":
        raise ParameterError(*value)
    raise {"busy": WorkerBusy, "norun": NoRun, "expired": WorkerBusy,
           "rig": RigUnavailable, "refused": RigRefused}.get(status, WorkerError)(value)


def _gain_payload(loop: str, gains: Mapping[str, Any], rig: RigConfig) -> Any:
    """Validate gains here, in the web process: a PidGains, an LQR K (designed here, not in
    the loop) or c_sky."""
    validate.mapping(loop, gains)
    if loop in ("force_pid", "position_pid"):
        return PidGains.from_mapping(gains, loop)
    if loop == "skyhook":
        validate.no_unknown_keys(loop, gains, {"c_sky_Nspm"})
        return validate.number("skyhook.c_sky_Nspm", gains.get("c_sky_Nspm"), 0.0, 1e5)
    if "kind" in gains:
        raise ParameterError("lqr.kind", "is not a known field; known fields: K, q_rattle, "
                             "q_tire, r_force, weights")
    try:
        controller = controller_from_mapping({"kind": "lqr", **gains}, 1.0)
    except ParameterError as exc:
        raise ParameterError(exc.field.replace("controller", "lqr", 1), exc.detail) from None
    return tuple(float(g) for g in controller.gain(rig.mechanics))


# -- the loop process -----------------------------------------------------------------------


class _ParentGoneError(Exception):
    """The web process is gone: the loop process ends."""


def _loop_main(cmd: Connection, data: Connection, replies: Connection, estop: Any,
               running: Any, rig: RigConfig, rig_link: tuple[str | None, bytes | None],
               frame_interval_s: float, priority: bool, parent_pid: int) -> None:
    """Entry point of the loop process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the web process's to handle
    loop = _Loop(cmd, Outbox(data), Outbox(replies), estop, running, rig, rig_link,
                 frame_interval_s, priority, parent_pid)
    with contextlib.suppress(_ParentGoneError, BrokenPipeError):
        loop.serve()


def _wait_until(due: float) -> float:
    """Sleep until SPIN_S before `due`, spin to it; the time the tick starts."""
    now = time.perf_counter()
    if due - now > SPIN_S:
        time.sleep(due - now - SPIN_S)
    while (now := time.perf_counter()) < due:
        pass
    return now


class _Loop:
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
            if command is None:
                continue
            if command[0] == "quit":
                return
            if command[0] == "start":
                self.start(*command[1:])
            elif command[0] == "gains":
                self.reply(command[1], "norun", "no run is going")

    def reply(self, request_id: int, status: str, value: Any) -> None:
        self.replies.put((request_id, status, value))
        self.replies.flush()

    def next_command(self) -> tuple[Any, ...] | None:
        if not self.cmd.poll(0):
            return None
        try:
            command: tuple[Any, ...] = self.cmd.recv()
        except EOFError:
            raise _ParentGoneError from None
        return command

    def check_parent(self) -> None:
        now = time.perf_counter()
        if now >= self.next_parent_check:
            if os.getppid() != self.parent_pid:
                raise _ParentGoneError
            self.next_parent_check = now + PARENT_CHECK_S

    def start(self, request_id: int, deadline: float, run_id: int,
              mapping: dict[str, Any], pace: str, seq: float) -> None:
        if time.perf_counter() > deadline:
            self.reply(request_id, "expired", "the start request came too late")
            return
        try:
            scenario = scenario_from_mapping(mapping)
            sim = self.build(scenario, pace)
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
        rt = self.priority and pace == "realtime" and set_realtime_priority(True)
        try:
            self.drive(run_id, scenario, sim, pace, seq, rt)
        except (_ParentGoneError, BrokenPipeError):
            sim.estop()  # a real rig's actuator goes to zero; nobody is left to tell
            raise
        except Exception as exc:  # a bug must not take the loop down: the run fails
            self.out.put(RunEnded(run_id, "failed", None, f"{type(exc).__name__}: {exc}",
                                  None))
            self.out.flush()
        finally:
            self.running.value = -1
            if rt:
                set_realtime_priority(False)
            if isinstance(sim, NetworkRun):
                sim.finish()

    def build(self, scenario: Scenario, pace: str) -> Stepper:
        """The simulator, or a run on the network rig (handshake done, first sample held)."""
        if self.rig_url is None:
            return Simulator(scenario, self.rig)
        if pace != "realtime":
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

    def drive(self, run_id: int, scenario: Scenario, sim: Stepper, pace: str,
              seq: float, rt: bool) -> None:
        """Tick by tick until the run ends; then the rest of the rows, metrics, RunEnded."""
        period, realtime = sim.period, pace == "realtime"
        rows = np.empty((sim.ticks, len(sim.columns)))
        frame = max(1, round(self.frame_interval_s / period))
        lateness = Lateness(period)
        t0 = time.perf_counter() + START_LEAD_S
        self.out.put(RunStarted(run_id, sim.ticks, scenario.control_rate_hz, sim.columns, pace,
                                t0))
        self.out.flush()
        sent_rows = sent_events = k = 0
        # a network run's first stats at once: its link's measured delay (server.rig gates
        # live gains with it)
        next_stats = t0 + (0.0 if isinstance(sim, NetworkRun) else STATS_INTERVAL_S)
        ending: str | None = None
        while not sim.done and ending is None:
            due = t0 + k * period
            start = _wait_until(due) if realtime else time.perf_counter()
            if realtime:
                lateness.add(start - due)
            if (pressed := self.estop[_SEQ]) != seq:
                sim.estop()
                latency_ms = max(0.0, start - self.estop[_PRESS_T]) * 1e3
                sim.events[-1]["latency_ms"] = latency_ms
                self.estop[_ACK_LATENCY_MS] = latency_ms  # the latency first, then its number
                self.estop[_ACK_SEQ] = pressed
                ending = "estopped"
            row = sim.step()
            if len(row) == 0:  # the network rig failed the run before this tick
                sent_events = self.send_events(run_id, sim, sent_events)
                break
            rows[k] = row
            k += 1
            sent_events = self.send_events(run_id, sim, sent_events)
            if k - sent_rows >= frame:
                self.out.put(Rows(run_id, sent_rows, rows[sent_rows:k].copy()))
                sent_rows = k
            if start >= next_stats:
                self.out.put(self.stats(run_id, pace, scenario, lateness, k, t0, start, rt,
                                        False, sim))
                next_stats = start + STATS_INTERVAL_S
            self.out.flush()
            if ending is None:
                ending = self.tick_commands(run_id, sim)
                sent_events = self.send_events(run_id, sim, sent_events)
        end = time.perf_counter()
        if sent_rows < k:
            self.out.put(Rows(run_id, sent_rows, rows[sent_rows:k].copy()))
        if isinstance(sim, NetworkRun):  # what the link lost and how long it took, in the run
            self.out.put(Event(run_id, {"kind": "link", "index": k, "t": k * period,
                                        **_link_summary(sim)}))
        self.out.put(self.stats(run_id, pace, scenario, lateness, k, t0, end, rt, True, sim))
        self.out.flush()
        self.out.put(self.ending(run_id, scenario, sim, rows[:k], ending))
        self.out.flush()

    def send_events(self, run_id: int, sim: Stepper, sent: int) -> int:
        for event in sim.events[sent:]:
            self.out.put(Event(run_id, dict(event)))
        return len(sim.events)

    def tick_commands(self, run_id: int, sim: Stepper) -> str | None:
        """Commands that came during the tick; "stopped" if the run is to end now."""
        self.check_parent()
        for _ in range(8):
            command = self.next_command()
            if command is None:
                return None
            kind = command[0]
            if kind == "quit":
                self.quit = True
                return "stopped"
            if kind == "stop" and command[1] in (None, run_id):
                return "stopped"
            if kind == "start":
                self.reply(command[1], "busy", f"run {run_id} holds the rig")
            elif kind == "gains":
                self.gains(run_id, sim, *command[1:])
        return None

    def gains(self, run_id: int, sim: Stepper, request_id: int, deadline: float,
              target: int | None, loop: str, payload: Any) -> None:
        if target not in (None, run_id):
            self.reply(request_id, "norun", f"run {target} is not running (run {run_id} is)")
            return
        if time.perf_counter() > deadline:
            self.reply(request_id, "expired", "the gains came too late; nothing changed")
            return
        try:
            if loop == "force_pid":
                index = sim.set_force_pid(payload)
            elif loop == "position_pid":
                index = sim.set_position_pid(payload)
            elif loop == "lqr":
                index = sim.set_lqr_gain(np.asarray(payload, dtype=float))
            else:
                index = sim.set_skyhook(float(payload))
        except ParameterError as exc:
            self.reply(request_id, "parameter", (exc.field, exc.detail))
            return
        self.reply(request_id, "ok", index)

    @staticmethod
    def stats(run_id: int, pace: str, scenario: Scenario, lateness: Lateness, ticks: int,
              t0: float, now: float, rt: bool, final: bool,
              sim: Stepper) -> LoopStats:
        ms = 1e3
        return LoopStats(
            run_id, pace, scenario.control_rate_hz, ticks, lateness.quantile_s(0.5) * ms,
            lateness.quantile_s(0.99) * ms, lateness.max_s * ms, lateness.overruns,
            ticks / (now - t0) if now > t0 else 0.0, rt, final,
            _link_summary(sim) if isinstance(sim, NetworkRun) else None)

    def ending(self, run_id: int, scenario: Scenario, sim: Stepper, rows: np.ndarray,
               ending: str | None) -> RunEnded:
        """How the run ended, with the metrics of every recorded row (after the loop)."""
        if sim.status == "diverged" and isinstance(sim, Simulator):
            try:
                sim.run()  # no rows left: raises the run's DivergenceError
            except DivergenceError as exc:
                return RunEnded(run_id, "failed", None, str(exc), None)
        status = ("failed" if sim.status == "failed" else
                  "estopped" if sim.status in ("tripped", "estopped") or ending == "estopped"
                  else "finished" if sim.status == "finished" else "stopped")
        trace = Trace(data=rows, rate_hz=scenario.control_rate_hz, airborne_s=sim.airborne_s,
                      status=sim.status, trip=sim.trip, events=list(sim.events),
                      columns=sim.columns)
        failure = sim.failure if isinstance(sim, NetworkRun) else None
        metrics: dict[str, float] | None = None
        try:
            metrics, error = (metrics_of(trace, scenario, self.rig) if len(rows) else None,
                              failure)
        except (ValueError, ArithmeticError) as exc:
            metrics, error = None, failure or f"metrics: {exc}"
        return RunEnded(run_id, status, metrics, error, sim.trip)
