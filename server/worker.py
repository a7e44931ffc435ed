"""The web process's handle of the loop process (server.loopprocess): LoopWorker.

    LoopWorker.start_run / set_gains / stop_run --commands pipe-->  polled once per tick
    LoopWorker.estop  -- shared memory counter ------------------>  read once per tick
    LoopWorker.poll   <--messages pipe (non-blocking writes)-----  RunStarted, Rows, Event,
                                                                    LoopStats, RunEnded

Commands and messages: server.loopmessages. The design, and why it is a process:
docs/design/loop-process.md.

Requests (`start_run`, `set_gains`) carry a deadline on ``time.perf_counter()`` (the shared
monotonic clock) and wait for their Reply on a pipe of their own, so `poll()` and a request
never read each other's messages; the loop refuses a request after its deadline, so a caller
that timed out knows nothing changed. Gains are validated (and an LQR K designed) here, in
the web process; the loop applies them between two ticks, bumplessly (sim.pid), and they
act from the tick index it returns.

E-stop: `estop()` bumps a counter in shared memory (with the press's time); the loop compares
it once per tick (server.estoplatch) and writes back the counter value it acted on and the
press-to-tick latency [ms] (`estop_ack`). No queue, lock or reply lies between the press and
the actuator.

Supervision (server.supervisor, docs/safety.md §Loop supervision): `restart()` replaces a
dead loop process, by the spare `launch_spare()` keeps warming at SCHED_IDLE when there is
one; what the dead process sent is still returned by `poll()`, and its run ends FAILED with
the signal or exit code. The e-stop counter and the running run id are the worker's, shared
with every process it starts. POSIX only (the fd transport).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import threading
import time
from collections.abc import Mapping
from multiprocessing.connection import Connection
from multiprocessing.context import SpawnProcess
from typing import Any

from server.looperrors import (
    WorkerBusy,
    WorkerError,
    WorkerGone,
    answer,
)
from server.loopmessages import (
    Command,
    GainPayload,
    Message,
    Quit,
    Reply,
    RunEnded,
    RunStarted,
    SetGains,
    StartRun,
    StopRun,
)
from server.loopprocess import ACK_LATENCY_MS, ACK_SEQ, PRESS_T, SEQ, loop_main
from server.loopspare import Spare, describe_exit, discard, set_idle_priority
from server.pipes import Inbox
from server.runstatus import Pace, RunStatus
from sim import validate
from sim.controller import controller_from_mapping
from sim.errors import ParameterError
from sim.params import RigConfig
from sim.pid import PidGains
from sim.scenario import Scenario

GAIN_LOOPS = ("force_pid", "position_pid", "lqr", "skyhook")
REPLY_GRACE_S = 0.2
"""A reply is waited for this long after its request's deadline (the loop's refusal)."""
DRAIN_S = 2.0
"""A dead loop process's messages are read for at most this long."""


class LoopWorker:
    """The handle of the loop process. Thread-safe; `estop` never waits for anything."""

    def __init__(self, rig: RigConfig, *, frame_interval_s: float = 0.025,
                 realtime_priority: bool = True, rig_url: str | None = None,
                 rig_key: bytes | None = None) -> None:
        self.rig = rig
        self.rig_url = rig_url  # None: the simulator; udp://HOST:PORT: a network rig
        if rig_url is not None and rig_key is None:
            raise ValueError("a network rig needs its rig key (wire.rigkey)")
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
        self._spare: Spare | None = None  # a warm process for restart (launch_spare)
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
        is still returned by the next `poll()`, and a run it was driving ends there FAILED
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
                discard(spare)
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
                discard(dead)
            spare = self._launch()
            # it warms up only on CPU time nobody else wants: never at the live rig's cost
            set_idle_priority(spare.process.pid, True)
            with self._spare_lock:
                self._spare = spare

    def _take_spare(self) -> Spare | None:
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
                for reply in spare.replies.read(0.0):
                    if isinstance(reply, Reply) and reply.request_id == 0:
                        spare.ready = reply.status == "ok"
                        spare.failed = reply.status != "ok"  # launch_spare replaces it
            return spare.ready

    def _launch(self) -> Spare:
        cmd_read, cmd_write = self._ctx.Pipe(duplex=False)
        data_read, data_write = self._ctx.Pipe(duplex=False)
        reply_read, reply_write = self._ctx.Pipe(duplex=False)
        process = self._ctx.Process(
            target=loop_main, name="quartercar-loop", daemon=True,
            args=(cmd_read, data_write, reply_write, self._estop, self._running, self.rig,
                  (self.rig_url, self.rig_key), self.frame_interval_s, self.realtime_priority,
                  os.getpid()),
        )
        process.start()
        for end in (cmd_read, data_write, reply_write):
            end.close()
        return Spare(process, cmd_write, Inbox(data_read), Inbox(reply_read))

    def _spawn(self, timeout_s: float, spare: Spare | None = None) -> None:
        """Make `spare` (or a new process) the loop process and wait until it is ready."""
        spare = spare if spare is not None else self._launch()
        process = spare.process
        set_idle_priority(process.pid, False)  # a spare (if it is one) now runs as any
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
            return describe_exit(code)
        return None

    @property
    def running_run_id(self) -> int | None:
        """The run the loop is driving now, as the loop sees it (its RunEnded may still be on
        its way to poll())."""
        run_id = int(self._running.value)
        return run_id if run_id >= 0 and self.alive else None

    def start_run(self, run_id: int, scenario: Scenario, pace: Pace | str,
                  timeout_s: float = 10.0) -> None:
        """Start run run_id of the validated `scenario` (sim.scenario.scenario_from_mapping's)
        at `pace`; ParameterError for a pace that is none (or a scenario this rig cannot run),
        WorkerBusy if a run is going. An e-stop pressed from now on stops it."""
        validate.choice("pace", str(pace), tuple(p.value for p in Pace))
        seq = self._estop[SEQ]
        with self._request_lock:
            request_id, deadline = self._next_request(timeout_s)
            self._send(StartRun(request_id, deadline, int(run_id), scenario, Pace(pace), seq))
            self._await_reply(request_id, deadline)

    def stop_run(self, run_id: int | None = None) -> None:
        """End the run (or only run_id): RunEnded STOPPED follows. Harmless with no run."""
        self._send(StopRun(run_id))

    def estop(self, pressed_at: float | None = None) -> int:
        """Actuator to zero within one tick: the loop reads this counter at every tick. Works
        with no run (then nothing happens) and with a dead or busy loop. `pressed_at` is the
        press's time on ``time.perf_counter()`` (default: now); returns the press's number
        for `estop_ack`."""
        with self._estop_lock:
            self._estop[PRESS_T] = time.perf_counter() if pressed_at is None else pressed_at
            self._estop[SEQ] += 1.0
            return int(self._estop[SEQ])

    def estop_ack(self) -> tuple[int, float]:
        """(the press number the loop last acted on, its press-to-tick latency in ms); the
        press `estop` returned has reached the loop once the first is at least it."""
        return int(self._estop[ACK_SEQ]), float(self._estop[ACK_LATENCY_MS])

    def set_gains(self, loop: str, gains: Mapping[str, Any], timeout_s: float = 1.0, *,
                  run_id: int | None = None) -> int:
        """New gains of the running test, bumpless, from the next tick; the tick index from
        which they act. ParameterError (bad gains, or the test has no such loop), NoRun, or
        WorkerBusy if the loop did not answer within timeout_s (then nothing changed)."""
        validate.choice("loop", loop, GAIN_LOOPS)
        payload = _gain_payload(loop, gains, self.rig)
        with self._request_lock:
            request_id, deadline = self._next_request(timeout_s)
            self._send(SetGains(request_id, deadline, run_id, loop, payload))
            return int(self._await_reply(request_id, deadline))

    def poll(self, timeout_s: float = 0.0) -> list[Message]:
        """The loop's messages since the last call, in order, waiting up to timeout_s for the
        first. If the loop process died during a run, that run ends FAILED here."""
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
                f" ({describe_exit(code)})" if code is not None else "")
            messages.append(RunEnded(self._open_run, RunStatus.FAILED, None, why, None))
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
                discard(spare)
            process = self._process
            if process is not None:
                with contextlib.suppress(WorkerGone):
                    self._send(Quit())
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

    def _send(self, command: Command) -> None:
        with self._send_lock:
            if self._cmd is None or (self._closed and not isinstance(command, Quit)):
                raise WorkerGone("the loop worker is not started or closed")
            try:
                self._cmd.send(command)
            except OSError as exc:
                raise WorkerGone(f"the loop process is gone: {exc}") from exc

    def _next_request(self, timeout_s: float) -> tuple[int, float]:
        """A new request's id and its deadline (time.perf_counter() + timeout_s); with the
        request lock held."""
        self._request_id += 1
        return self._request_id, time.perf_counter() + timeout_s

    def _await_reply(self, request_id: int, deadline: float) -> Any:
        replies = self._replies
        if replies is None:
            raise WorkerGone("the loop worker is not started")
        while True:
            remaining = deadline + REPLY_GRACE_S - time.perf_counter()
            for reply in replies.read(max(0.0, remaining)):
                if isinstance(reply, Reply) and reply.request_id == request_id:
                    return answer(reply)
            if replies.eof:
                raise WorkerGone("the loop process is gone")
            if remaining <= 0:
                raise WorkerBusy("the loop did not answer in time; nothing was changed")


def _gain_payload(loop: str, gains: Mapping[str, Any], rig: RigConfig) -> GainPayload:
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


