"""Supervision of the loop process: a dead loop process is replaced, with a bounded rate.

    RestartBackoff  when the next restart is due, from the deaths so far (pure: time is an
                    argument, tested on a fake clock)
    Supervisor      a thread that watches `LoopWorker.alive` every `interval_s` and restarts
                    the process (`LoopWorker.restart`) when the backoff says so

Backoff (docs/safety.md §Loop supervision). The n-th death in a row is restarted after

    delay(1) = 0,   delay(n) = min(first_backoff_s · 2^(n − 2), max_backoff_s)   for n ≥ 2

so a process that keeps dying is restarted at most once per `max_backoff_s` (30 s). A
process that ran `stable_s` (60 s) or longer before it died counts as the first death again.
A restart that fails (the new process does not come up) counts as a death.

Spare. With `spare` (the server's setting `loop_spare`, on by default), a second loop
process is kept warm beside the first (`LoopWorker.launch_spare`): a restart takes it, so the
replacement is ready at once instead of after the seconds a new process needs to import and
load the simulator (6-10 s on the loaded development VM); a new spare is launched right
after. A spare warms up at SCHED_IDLE (Linux): only on CPU time nothing else wants, so it
never slows the live loop or the web side; it gets the normal policy when it takes over. A
spare that dies by itself is relaunched with the same backoff.

The run that was going when the process died has already been failed with the exit code or
signal by `LoopWorker` (its RunEnded reaches the pump as any other). The e-stop counter lives
in shared memory owned by the worker, not by the process: a press while no process runs only
bumps it, and a run started on the new process compares against the value at its start, so
it inherits no stale press.
"""

from __future__ import annotations

import logging
import threading
import time
from datetime import UTC, datetime

from server.looperrors import WorkerError
from server.worker import LoopWorker

log = logging.getLogger("quartercar.supervisor")

FIRST_BACKOFF_S = 1.0
MAX_BACKOFF_S = 30.0
STABLE_S = 60.0
RECENT_S = 60.0
"""/api/health stays "degraded" this long after a death, also once the process is replaced
(a replacement from the spare takes well under the time a client polls in)."""
RESTART_TIMEOUT_S = 120.0
"""How long a new loop process may take to be ready (it loads the compiled simulator)."""


class RestartBackoff:
    """When to restart a process that died; see the module docstring for the delays.

    Call `started(now)` when a process is up, `died(now)` when it is found dead (it returns
    when the restart is due), and `due(now)` to ask whether that time has come. Times are
    seconds on any monotonic clock.
    """

    def __init__(self, first_backoff_s: float = FIRST_BACKOFF_S,
                 max_backoff_s: float = MAX_BACKOFF_S, stable_s: float = STABLE_S) -> None:
        if not 0.0 < first_backoff_s <= max_backoff_s:
            raise ValueError("first_backoff_s must be > 0 and <= max_backoff_s, got "
                             f"{first_backoff_s!r} and {max_backoff_s!r}")
        if not stable_s > 0.0:
            raise ValueError(f"stable_s must be > 0, got {stable_s!r}")
        self.first_backoff_s = first_backoff_s
        self.max_backoff_s = max_backoff_s
        self.stable_s = stable_s
        self.deaths_in_a_row = 0
        self.restarts = 0
        self._started_at: float | None = None
        self._due_at: float | None = None

    def started(self, now: float) -> None:
        """A process is up (the first one, or a restart)."""
        if self._due_at is not None:
            self.restarts += 1
        self._started_at = now
        self._due_at = None

    def died(self, now: float) -> float:
        """The process was found dead (or a restart failed) at `now`; when to restart it."""
        if self._started_at is not None and now - self._started_at >= self.stable_s:
            self.deaths_in_a_row = 0
        self._started_at = None
        self.deaths_in_a_row += 1
        self._due_at = now + self.delay_s(self.deaths_in_a_row)
        return self._due_at

    def delay_s(self, deaths_in_a_row: int) -> float:
        if deaths_in_a_row <= 1:
            return 0.0
        return min(self.first_backoff_s * 2.0 ** (deaths_in_a_row - 2), self.max_backoff_s)

    def due(self, now: float) -> bool:
        """Whether a restart is due now (False while a process is up)."""
        return self._due_at is not None and now >= self._due_at

    @property
    def due_at(self) -> float | None:
        return self._due_at


class Supervisor(threading.Thread):
    """Restarts the worker's loop process when it dies, as `backoff` allows, until `stop()`.

    `problem` is None while the process is up, else a sentence for /api/health.
    """

    def __init__(self, worker: LoopWorker, backoff: RestartBackoff | None = None, *,
                 spare: bool = True, interval_s: float = 0.1,
                 restart_timeout_s: float = RESTART_TIMEOUT_S) -> None:
        super().__init__(name="quartercar-supervisor", daemon=True)
        self.worker = worker
        self.backoff = backoff if backoff is not None else RestartBackoff()
        self.spare = spare
        self.spare_backoff = RestartBackoff()  # a spare that keeps dying is not relaunched
        self.interval_s = interval_s
        self.restart_timeout_s = restart_timeout_s
        self._stopping = threading.Event()
        self._lock = threading.Lock()
        self._problem: str | None = None
        self._death: tuple[str, float] | None = None  # the last death: its reason and time
        self._replaced: tuple[str, float] | None = None
        self.backoff.started(time.monotonic())

    @property
    def problem(self) -> str | None:
        """Why no loop process can take a run now (dead, being restarted), or None."""
        with self._lock:
            return self._problem

    def recent_death(self, now: float) -> str | None:
        """The last death and its replacement, for RECENT_S after the death (None after)."""
        with self._lock:
            if self._replaced is None or now - self._replaced[1] > RECENT_S:
                return None
            return self._replaced[0]

    @property
    def restarts(self) -> int:
        return self.backoff.restarts

    def stop(self) -> None:
        self._stopping.set()

    def run(self) -> None:
        while not self._stopping.wait(self.interval_s):
            if self.worker.closed:
                return
            try:
                self._watch(time.monotonic())
            except Exception:  # e.g. no memory to start a process: log, keep watching
                log.exception("supervisor: the loop process could not be looked after")

    def _watch(self, now: float) -> None:
        """One check: keep a spare while the process is up; else note the death and restart
        when the backoff says so."""
        if self.worker.alive:
            if self.spare and not self.worker.has_spare:
                self._keep_a_spare(now)
            return
        if self.backoff.due_at is None:  # just found dead
            why = self.worker.exit_reason or "it is not running"
            due = self.backoff.died(now)
            text = f"the loop process died ({why}) at {_now()}"
            with self._lock:
                self._death = (text, now)
            self._set_problem(f"{text}; restarting")
            log.warning("the loop process died (%s); restart in %.1f s (death %d in a row)",
                        why, due - now, self.backoff.deaths_in_a_row)
        if self.backoff.due(now) and not self._stopping.is_set():
            self._restart()

    def _restart(self) -> None:
        try:
            self.worker.restart(self.restart_timeout_s)
        except WorkerError as exc:
            now = time.monotonic()
            due = self.backoff.died(now)
            self._set_problem(f"the loop process could not be restarted ({exc}); next try "
                              f"in {due - now:.0f} s")
            log.error("the loop process could not be restarted (%s); next try in %.1f s",
                      exc, due - now)
            return
        now = time.monotonic()
        self.backoff.started(now)
        with self._lock:
            if self._death is not None:
                self._replaced = (f"{self._death[0]}; replaced by pid {self.worker.pid}",
                                  self._death[1])
        self._set_problem(None)
        log.warning("the loop process was restarted (pid %s, restart %d)", self.worker.pid,
                    self.backoff.restarts)
        if self.spare:  # the spare was taken (or there was none): the next one, at once
            self.worker.launch_spare()
            self.spare_backoff.started(now)

    def _keep_a_spare(self, now: float) -> None:
        """No spare process: launch one, at once the first time and after a restart took
        it, with the backoff when spares die by themselves."""
        if self.spare_backoff.due_at is None:
            self.spare_backoff.died(now)
        if self.spare_backoff.due(now):
            self.worker.launch_spare()
            self.spare_backoff.started(now)

    def _set_problem(self, text: str | None) -> None:
        with self._lock:
            self._problem = text


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")
