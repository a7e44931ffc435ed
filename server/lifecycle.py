"""A run's life on the web side, in one place: the state machine and the decision of how a
run ended (docs/design/run-lifecycle.md).

    reserve ─ queued ─▶ QUEUED ─ started ─▶ RUNNING ─ ended ─▶ FINISHED | STOPPED | ESTOPPED
                           │                                   | TRIPPED | FAILED | INTERRUPTED
                           └─ refused / ended ─▶ STOPPED | ESTOPPED | FAILED | INTERRUPTED

`Lifecycle` holds the one run that holds the rig (at most one), and decides its final
status from what the loop reported (RunStarted, RunEnded with its status, error and trip,
the loop dying: a RunEnded "failed"), from the store failing during the run (the storage
trip) and from the server stopping. It does no I/O and knows no HTTP: the coordinator
(server.rig) and the pump (server.pump) call it and act on its answers. Its methods may be
called from any thread (one lock, never held while calling out).
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from server.channels import Channels
from server.rigerrors import RigBusy, RunNotLive
from server.runstatus import END_STATUSES, INTERRUPTED_ERROR, Pace, RunStatus
from sim.scenario import Scenario

TRANSITIONS: Mapping[RunStatus, frozenset[RunStatus]] = {
    RunStatus.QUEUED: frozenset({RunStatus.RUNNING, RunStatus.STOPPED, RunStatus.ESTOPPED,
                                 RunStatus.FAILED, RunStatus.INTERRUPTED}),
    RunStatus.RUNNING: frozenset(END_STATUSES),
    **{status: frozenset() for status in END_STATUSES},
}
"""The statuses each status may change to. A queued run has not ticked, so it cannot have
finished or breached a limit; a final status is final."""

STORAGE_STOPPED = "the run was stopped"
"""Appended to the storage reason in the error of a run the storage trip ended."""
INTERRUPTED = INTERRUPTED_ERROR
"""The error of a run cut short by the server stopping (also server.store's, on opening)."""


class TransitionRefused(ValueError):  # noqa: N818 (a refusal, as RigBusy)
    """A status change the state machine does not allow."""


def check_transition(old: RunStatus, new: RunStatus) -> None:
    """TransitionRefused unless a run may go from `old` to `new` (TRANSITIONS)."""
    if new not in TRANSITIONS[old]:
        raise TransitionRefused(f"a {old} run cannot become {new}")


@dataclass(frozen=True)
class LiveRun:
    """The run holding the rig, as the web side knows it from its start."""

    run_id: int
    scenario: Scenario
    channels: Channels
    pace: Pace
    status: RunStatus = RunStatus.QUEUED
    delay_ticks: int | None = None
    """The link delay the loop measured (a network rig's LoopStats), once it reported one."""
    storage_trip: str | None = None
    """The storage failure's reason, once the storage trip stopped this run."""

    @property
    def name(self) -> str:
        return self.scenario.name


@dataclass(frozen=True)
class Ending:
    """How a run ended, as it is stored and streamed."""

    run_id: int
    status: RunStatus
    error: str | None
    metrics: dict[str, float] | None


def decide_end(current: RunStatus, reported: str, error: str | None,
               metrics: dict[str, float] | None, trip: Mapping[str, Any] | None, *,
               storage_trip: str | None, server_stopping: bool) -> tuple[RunStatus,
                                                                          str | None,
                                                                          dict[str, float]
                                                                          | None]:
    """(status, error, metrics) of a run that was `current` when the loop reported its end
    as `reported` (with `error`, `metrics`, `trip`), the one rule for a run's final status:

    1. the storage trip stopped it: failed, error "<reason>; the run was stopped
       (<loop's error>)", metrics None (they would cover rows never stored);
    2. a limit trip: tripped (a loop that reports it as "estopped" with its trip dict, as
       before `tripped` existed, gives tripped too);
    3. stopped while the server stops: interrupted, error INTERRUPTED, metrics kept;
    4. an unknown status, or one the state machine does not allow from `current` (a queued
       run reported finished): failed, with an error naming what the loop said;
    5. else what the loop reported.
    """
    if storage_trip is not None:
        full = f"{storage_trip}; {STORAGE_STOPPED}" + (f" ({error})" if error else "")
        return RunStatus.FAILED, full, None
    try:
        status = RunStatus(reported)
    except ValueError:
        return RunStatus.FAILED, f"the loop ended the run with an unknown status {reported!r}" \
            + (f" ({error})" if error else ""), None
    if status is RunStatus.ESTOPPED and trip is not None:
        status = RunStatus.TRIPPED
    if status is RunStatus.STOPPED and server_stopping:
        return RunStatus.INTERRUPTED, INTERRUPTED, metrics
    if status not in TRANSITIONS[current]:
        return RunStatus.FAILED, (f"the loop ended a {current} run as {status}"
                                  + (f" ({error})" if error else "")), None
    return status, error, metrics


class Lifecycle:
    """The one live run and its transitions; see the module docstring.

    A start: `reserve()` (RigBusy while a run holds the rig or another start is going),
    then `queued(...)` once the run is stored, then `release()` whatever happened. The
    loop's answers: `started`, `link_delay`, `ended`; `refused` for a start the loop never
    took; `storage_tripped` when the store fails during the run; `server_stopping` before
    the loop is closed.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._live: LiveRun | None = None
        self._starting = False
        self._server_stopping = False

    @property
    def live(self) -> LiveRun | None:
        """The run holding the rig (queued or running), if any."""
        return self._live

    def require_live(self, run_id: int) -> LiveRun:
        """The live run if it is `run_id`, else RunNotLive."""
        live = self._live
        if live is None or live.run_id != run_id:
            raise RunNotLive(run_id)
        return live

    # -- a start ------------------------------------------------------------------------

    def reserve(self) -> None:
        """Take the right to start a run: RigBusy while one holds the rig or is starting."""
        with self._lock:
            if self._live is not None:
                raise RigBusy(f"run {self._live.run_id} holds the rig; stop it first")
            if self._starting:
                raise RigBusy("another run is being started")
            self._starting = True

    def release(self) -> None:
        """The start is over (the run queued, or refused)."""
        with self._lock:
            self._starting = False

    def queued(self, run_id: int, scenario: Scenario, channels: Channels,
               pace: Pace) -> LiveRun:
        """The stored run `run_id` holds the rig from now, before the loop is asked to start
        it (its RunEnded may come at once). Only between reserve() and release()."""
        with self._lock:
            if not self._starting:
                raise TransitionRefused("a run is queued only by the start that reserved")
            if self._live is not None:
                raise TransitionRefused(f"run {self._live.run_id} holds the rig")
            self._live = LiveRun(run_id, scenario, channels, Pace(pace))
            return self._live

    def refused(self, run_id: int, error: str) -> Ending:
        """The loop never took the queued run: it ends failed with `error`."""
        with self._lock:
            live = self._take(run_id)
            if live is not None:
                check_transition(live.status, RunStatus.FAILED)
            return Ending(run_id, RunStatus.FAILED, error, None)

    # -- what the loop reports ------------------------------------------------------------

    def started(self, run_id: int) -> LiveRun | None:
        """RunStarted: queued → running; the run as now known, or None for a run that does
        not hold the rig (a stray message, changed nothing)."""
        with self._lock:
            live = self._live
            if live is None or live.run_id != run_id:
                return None
            check_transition(live.status, RunStatus.RUNNING)
            self._live = replace(live, status=RunStatus.RUNNING)
            return self._live

    def link_delay(self, run_id: int, delay_ticks: int) -> None:
        """The network rig's link delay the loop measured for the live run (LoopStats)."""
        with self._lock:
            if self._live is not None and self._live.run_id == run_id:
                self._live = replace(self._live, delay_ticks=int(delay_ticks))

    def storage_tripped(self, run_id: int, reason: str) -> bool:
        """The store failed during the running run: it will end failed with `reason`. True
        the first time for this run (the caller then presses the e-stop and tells the
        clients), False if it was tripped already or is not running."""
        with self._lock:
            live = self._live
            if live is None or live.run_id != run_id or live.storage_trip is not None \
                    or live.status is not RunStatus.RUNNING:
                return False
            self._live = replace(live, storage_trip=reason)
            return True

    def server_stopping(self) -> None:
        """The server is stopping: a run the loop now reports stopped was interrupted."""
        with self._lock:
            self._server_stopping = True

    def ended(self, run_id: int, reported: str, error: str | None,
              metrics: dict[str, float] | None, trip: Mapping[str, Any] | None) -> Ending:
        """RunEnded (or the loop dying: its RunEnded "failed"): the run's final status, by
        decide_end; the rig is free from now. A run that does not hold the rig (its start
        already refused) is judged as if it had been running."""
        with self._lock:
            live = self._take(run_id)
            stopping = self._server_stopping
        current = live.status if live is not None else RunStatus.RUNNING
        status, text, kept = decide_end(
            current, reported, error, metrics, trip,
            storage_trip=live.storage_trip if live is not None else None,
            server_stopping=stopping)
        return Ending(run_id, status, text, kept)

    def _take(self, run_id: int) -> LiveRun | None:
        """The live run if it is `run_id`, no longer live; lock held."""
        live = self._live
        if live is None or live.run_id != run_id:
            return None
        self._live = None
        return live
