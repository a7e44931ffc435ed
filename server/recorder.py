"""The recorder: the one thread that writes runs to the store, and the storage trip.

    pump thread --append/mark_running/add_event/finish (never blocks)--> queue --> recorder
    request thread --create_run/probe (waits at most timeout_s)------------------^    thread
                                                                              Store (SQLite)

Nothing that feeds the live stream waits for the disk: the pump hands every frame to the
stream hub at once and only queues the write here. Samples are written at most every
`commit_interval_s` (0.5 s: a crash loses at most that much); any other write first writes
the samples queued before it, so the store sees every write in the order it was queued.

Storage failure (docs/safety.md §Storage failure). A write that raises (SQLite's "database or
disk is full", "disk I/O error", an OSError) or that has not returned after `stall_s`
(`StallWatch`, checked by the pump every 20 ms with `check(now)`) latches a
`StorageFailure`; `on_failure` is called once per latch (the rig presses the e-stop; the
pump trips the run at its next pass).
While latched:
- the write that failed and every write but samples after it are kept in order ("owed");
  samples are dropped and counted (`dropped`): a run's rows after a missing block would
  leave a gap, and the run is being stopped anyway; `create_run` is refused;
- `ended(run_id)` gives the status and error of a run whose end is not in the database yet,
  so the API reports "failed", not "running", meanwhile (on a working store it gives None:
  a run the API shows ended has all its rows stored);
- every `retry_interval_s`, and on a start request's `probe()`, `Store.probe(probe_bytes)`
  checks for room (that much more, in the folder and in SQLite); when there is, the owed
  writes go through in order, and once all did the latch clears.
If the server stops while writes are owed they are lost, and the next start marks a run left
"running" as "interrupted" (server.store).
"""

from __future__ import annotations

import collections
import contextlib
import functools
import logging
import sqlite3
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

import numpy as np

from server.runstatus import RunStatus
from server.store import Store
from sim.scenario import Scenario

log = logging.getLogger("quartercar.recorder")

COMMIT_INTERVAL_S = 0.5
RETRY_INTERVAL_S = 1.0
PROBE_BYTES = 256 * 1024
"""Room a failed store must have again before new runs may start."""
STORAGE_ERRORS = (sqlite3.Error, OSError)
"""What a write to the store raises when the storage, not the caller, is at fault."""


class StallWatch:
    """How long the write in progress has been going; a stall beyond `limit_s`.

    Pure: the caller passes the time (seconds on a monotonic clock). `begin(now)` when a
    write starts, `end(now)` when it returns, `stalled(now)` is true while a write has been
    going for more than limit_s.
    """

    def __init__(self, limit_s: float) -> None:
        if not limit_s > 0.0:
            raise ValueError(f"limit_s must be > 0, got {limit_s!r}")
        self.limit_s = limit_s
        self.longest_s = 0.0
        self._since: float | None = None

    def begin(self, now: float) -> None:
        self._since = now

    def end(self, now: float) -> None:
        if self._since is not None:
            self.longest_s = max(self.longest_s, now - self._since)
        self._since = None

    def going_for(self, now: float) -> float:
        """Seconds the write in progress has been going; 0 when none is."""
        return 0.0 if self._since is None else max(0.0, now - self._since)

    def stalled(self, now: float) -> bool:
        return self.going_for(now) > self.limit_s


@dataclass(frozen=True)
class StorageFailure:
    """Why the store cannot write: `reason` ("storage: …"), since when (ISO 8601 UTC)."""

    reason: str
    since: str
    since_monotonic_s: float


class StorageUnavailableError(RuntimeError):
    """The store cannot write now (the failure's reason), or did not answer in time."""


@dataclass(eq=False)
class _Call:
    """A write that a request thread waits for."""

    fn: Callable[[], Any]
    what: str
    done: threading.Event = field(default_factory=threading.Event)
    result: Any = None
    error: str | None = None
    abandoned: bool = False  # the caller gave up waiting
    on_late: Callable[[Any], None] | None = None  # for a result nobody waits for any more


@dataclass(frozen=True, eq=False)
class _Samples:
    run_id: int
    first_index: int
    rows: np.ndarray


@dataclass(frozen=True, eq=False)
class _Write:
    """A write nobody waits for (mark_running, add_event, finish)."""

    what: str
    fn: Callable[[], Any]
    end_of: int | None = None  # the run whose end this writes


class _Probe(_Call):
    """Retry the owed writes and probe the store now."""


_Item = _Call | _Samples | _Write


class Recorder(threading.Thread):
    """Writes runs to `store` in its own thread; see the module docstring."""

    def __init__(self, store: Store, *, stall_s: float,
                 on_failure: Callable[[StorageFailure], None] | None = None,
                 commit_interval_s: float = COMMIT_INTERVAL_S,
                 retry_interval_s: float = RETRY_INTERVAL_S,
                 probe_bytes: int = PROBE_BYTES) -> None:
        super().__init__(name="quartercar-recorder", daemon=True)
        self.store = store
        self.on_failure = on_failure
        self.commit_interval_s = commit_interval_s
        self.retry_interval_s = retry_interval_s
        self.probe_bytes = probe_bytes
        self._watch = StallWatch(stall_s)
        self._lock = threading.Lock()  # the queue, the watch, the failure, the owed ends
        self._wake = threading.Condition(self._lock)
        self._queue: collections.deque[_Item] = collections.deque()
        self._stopping = False
        self._failure: StorageFailure | None = None
        self._ends: dict[int, tuple[str, str | None]] = {}  # queued or owed, not yet stored
        # the writer thread's own state
        self._samples: list[_Samples] = []
        self._owed: collections.deque[_Write] = collections.deque()
        self._broken: set[int] = set()  # runs whose sample writes failed
        self.dropped: collections.Counter[int] = collections.Counter()
        self._last_commit = time.monotonic()
        self._next_retry = 0.0

    # -- any thread, never blocks ---------------------------------------------------------

    def append(self, run_id: int, first_index: int, rows: np.ndarray) -> None:
        self._put(_Samples(run_id, first_index, rows))

    def mark_running(self, run_id: int) -> None:
        self._put(_Write(f"marking run {run_id} running",
                         lambda: self.store.mark_running(run_id)))

    def add_event(self, run_id: int, event: Mapping[str, Any]) -> None:
        event = dict(event)
        self._put(_Write(f"storing an event of run {run_id}",
                         lambda: self.store.add_event(run_id, event)))

    def finish(self, run_id: int, status: str, metrics: Mapping[str, Any] | None,
               error: str | None) -> None:
        with self._lock:
            self._ends[run_id] = (status, error)
        self._put(_Write(f"ending run {run_id}",
                         lambda: self.store.finish(run_id, status, metrics, error),
                         end_of=run_id))

    def ended(self, run_id: int) -> tuple[str, str | None] | None:
        """(status, error) of the run's end while the storage is failing and that end is not
        in the store yet (queued or owed). None otherwise, also while an end is only queued
        on a working store: a reader that sees a run ended must find all its rows stored."""
        with self._lock:
            return self._ends.get(run_id) if self._failure is not None else None

    @property
    def failure(self) -> StorageFailure | None:
        with self._lock:
            return self._failure

    @property
    def longest_write_s(self) -> float:
        with self._lock:
            return self._watch.longest_s

    def write_going_for(self, now: float) -> float:
        """Seconds the write in progress has been going (0 when none is)."""
        with self._lock:
            return self._watch.going_for(now)

    def check(self, now: float) -> StorageFailure | None:
        """The latched failure, latching a stall first if a write has gone on too long."""
        with self._lock:
            if self._failure is None and self._watch.stalled(now):
                reason = (f"storage: a write has not returned for "
                          f"{self._watch.going_for(now):.1f} s (limit storage_stall_s = "
                          f"{self._watch.limit_s:g} s)")
                self._failure = StorageFailure(reason, _iso_now(), now)
                latched = self._failure
            else:
                return self._failure
        self._notify(latched)
        return latched

    # -- request threads: wait at most timeout_s ------------------------------------------

    def create_run(self, name: str, scenario: Scenario | Mapping[str, Any],
                   parameters: Mapping[str, Any], columns: Sequence[str], rate_hz: float,
                   pace: str, *,
                   timeout_s: float) -> int:
        """Store.create_run in the writer thread. StorageUnavailableError if it failed or took
        longer than timeout_s (a run created later anyway is ended "failed")."""
        def late(run_id: Any) -> None:
            self.finish(int(run_id), RunStatus.FAILED, None,
                        "storage: creating the run took too long; it never started")

        call = _Call(lambda: self.store.create_run(name, scenario, parameters, columns,
                                                   rate_hz, pace),
                     "creating a run", on_late=late)
        return int(self._wait(call, timeout_s))

    def probe(self, timeout_s: float) -> StorageFailure | None:
        """Retry the owed writes and probe the store now, in the writer thread; the failure
        still latched after that (None: the store writes again)."""
        call = _Probe(lambda: None, "probing")
        with contextlib.suppress(StorageUnavailableError):
            self._wait(call, timeout_s)
        return self.failure

    def close(self, timeout_s: float = 10.0) -> bool:
        """Write what is queued and end the thread; False if it did not end in time."""
        with self._lock:
            self._stopping = True
            self._wake.notify()
        self.join(timeout_s)
        if self.is_alive():
            log.error("the recorder did not finish writing within %.0f s", timeout_s)
            return False
        if self._owed:
            log.error("storage: %d writes could not be stored before the server stopped "
                      "(%s)", len(self._owed), self._failure.reason if self._failure else "")
        return True

    def _put(self, item: _Item) -> None:
        with self._lock:
            self._queue.append(item)
            self._wake.notify()

    def _wait(self, call: _Call, timeout_s: float) -> Any:
        self._put(call)
        if not call.done.wait(timeout_s):
            with self._lock:
                if not call.done.is_set():
                    call.abandoned = True
            if call.abandoned:
                failure = self.failure
                raise StorageUnavailableError(failure.reason if failure else
                                         f"storage: {call.what} took more than {timeout_s:g} s")
        if call.error is not None:
            raise StorageUnavailableError(call.error)
        return call.result

    # -- the writer thread ----------------------------------------------------------------

    def run(self) -> None:
        while True:
            with self._lock:
                if not self._queue and not self._stopping:
                    self._wake.wait(self._sleep_s(time.monotonic()))
                items = list(self._queue)
                self._queue.clear()
                stopping = self._stopping
            try:
                for item in items:
                    self._handle(item)
                now = time.monotonic()
                if self._samples and (stopping or
                                      now - self._last_commit >= self.commit_interval_s):
                    self._write_samples()
                if self.failure is not None and now >= self._next_retry and not stopping:
                    self._recover()
            except Exception:  # a bug here must not stop the recording: log, go on
                log.exception("recorder: a write could not be handled")
            if stopping:
                with self._lock:
                    if not self._queue:
                        return

    def _sleep_s(self, now: float) -> float:
        waits = [1.0]
        if self._samples:
            waits.append(self._last_commit + self.commit_interval_s - now)
        if self._failure is not None:
            waits.append(self._next_retry - now)
        return max(0.01, min(waits))

    def _handle(self, item: _Item) -> None:
        if isinstance(item, _Samples):
            self._samples.append(item)
            return
        self._write_samples()  # what was queued before this goes first
        failure = self.failure
        if isinstance(item, _Probe):
            self._recover()
            self._answer(item, None, None)
        elif failure is not None and isinstance(item, _Call):  # refused while failing
            self._answer(item, None, failure.reason)
        elif failure is not None or self._owed:  # kept, in order, for when the store works
            assert isinstance(item, _Write)
            self._owed.append(item)
        else:
            self._attempt(item)

    def _attempt(self, item: _Write | _Call) -> bool:
        """One write; False (and kept owed) when the storage failed."""
        ok, result, error = self._guarded(item.what, item.fn)
        if not ok:
            if isinstance(item, _Call):
                self._answer(item, None, error)
            else:
                self._owed.append(item)
            return False
        if isinstance(item, _Call):
            self._answer(item, result, error)
        elif item.end_of is not None:
            with self._lock:
                self._ends.pop(item.end_of, None)
        return True

    def _guarded(self, what: str, fn: Callable[[], Any]) -> tuple[bool, Any, str | None]:
        """(False, None, reason) when the storage failed; a caller's mistake (ValueError, an
        unknown run) is logged, and counts as done: retrying it would fail forever."""
        with self._lock:
            self._watch.begin(time.monotonic())
        try:
            return True, fn(), None
        except STORAGE_ERRORS as exc:
            reason = f"storage: {exc} ({type(exc).__name__} while {what})"
            self._latch(reason)
            return False, None, reason
        except (ValueError, LookupError) as exc:  # a bad write, an unknown run
            log.error("recorder: %s refused: %s", what, exc)
            return True, None, f"{what}: {exc}"
        finally:
            with self._lock:
                self._watch.end(time.monotonic())

    def _answer(self, call: _Call, result: Any, error: str | None) -> None:
        with self._lock:
            late = call.abandoned
            call.result, call.error = result, error
            call.done.set()
        if late and error is None and call.on_late is not None:
            call.on_late(result)

    def _write_samples(self) -> None:
        """The queued samples, one transaction per run's contiguous block."""
        pending, self._samples = self._samples, []
        self._last_commit = time.monotonic()
        start = 0
        for end in range(1, len(pending) + 1):
            if end < len(pending) and pending[end].run_id == pending[start].run_id:
                continue
            run_id, block = pending[start].run_id, pending[start:end]
            start = end
            n = sum(len(s.rows) for s in block)
            if run_id in self._broken or self._owed or self.failure is not None:
                self._drop(run_id, block[0].first_index, n)
                continue
            rows = np.concatenate([s.rows for s in block]) if len(block) > 1 else block[0].rows
            write = functools.partial(self.store.append_samples, run_id, block[0].first_index,
                                      rows)
            ok, _, _ = self._guarded(f"storing samples of run {run_id}", write)
            if not ok:
                self._drop(run_id, block[0].first_index, n)

    def _drop(self, run_id: int, first_index: int, n: int) -> None:
        """Samples not stored; the run's later ones neither (they would leave a gap)."""
        if run_id not in self._broken:
            self._broken.add(run_id)
            log.error("storage: the samples of run %d from index %d on are not stored",
                      run_id, first_index)
        self.dropped[run_id] += n

    def _recover(self) -> None:
        """Probe; if the store has room again, write the owed writes in order and clear the
        latch once all went through."""
        self._next_retry = time.monotonic() + self.retry_interval_s
        ok, _, _ = self._guarded("probing for free space",
                                 lambda: self.store.probe(self.probe_bytes))
        if not ok:
            return
        while self._owed:
            if not self._attempt(self._owed.popleft()):
                self._owed.rotate(1)  # _attempt put it at the end: back to the front
                return
        with self._lock:
            cleared, self._failure = self._failure, None
        if cleared is not None:
            log.warning("the store writes again (it failed: %s)", cleared.reason)

    def _latch(self, reason: str) -> None:
        with self._lock:
            if self._failure is not None:
                return
            self._failure = StorageFailure(reason, _iso_now(), time.monotonic())
            latched = self._failure
        log.error("%s", reason)
        self._notify(latched)

    def _notify(self, failure: StorageFailure) -> None:
        if self.on_failure is not None:
            try:
                self.on_failure(failure)
            except Exception:
                log.exception("recorder: the storage failure handler failed")


def _iso_now() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")
