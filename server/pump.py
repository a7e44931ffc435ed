"""The pump: one thread that carries the loop's messages to the stream and the recorder, and
reports them to the run's lifecycle (server.lifecycle), which decides how the run ended.

    loop process --(Rows, Event, LoopStats, RunEnded)--> pump thread --> StreamHub (at once)
                                                              |      \\-> Recorder (a queue)
                                                              \\-> Lifecycle (started, ended)

Rows are encoded to one QCS1 frame each (once, for every client) and handed to the hub at
once; the write to the store is only queued (server.recorder), so a slow, full or frozen
disk never delays the stream, and the loop process never waits for anyone: it only sends.
The run's name and channels come from the lifecycle, which the coordinator told at the
start; nothing is read back from the store.

Storage trip (docs/safety.md §Storage failure). Every pass (at most `poll_s` apart) the pump
asks the recorder whether the storage failed (`Recorder.check`, which also latches a write
stalled past `storage_stall_s`). A failure during a run presses the e-stop (the loop zeroes
the actuator at its next tick and ends the run), sends a "trip" event naming the storage
reason, and tells the lifecycle, which ends the run "failed" (metrics null) with the error
"<reason>; the run was stopped". The recorder's own `on_failure` presses the e-stop too,
from the writer thread, so that the press does not wait for the pump's next pass.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from dataclasses import asdict, dataclass
from typing import Any

from server.channels import Channels
from server.hub import StreamHub
from server.lifecycle import Ending, Lifecycle
from server.loopmessages import Event, LoopStats, Rows, RunEnded, RunStarted
from server.recorder import Recorder
from server.runstatus import RunStatus
from server.worker import LoopWorker
from wire import qcs1 as protocol

log = logging.getLogger("quartercar.pump")

SILENT_ENDS = frozenset({RunStatus.ESTOPPED, RunStatus.TRIPPED, RunStatus.INTERRUPTED})
"""Ends without an end event of their own kind: an estop or trip event has been sent
already; an interrupted run has none."""


@dataclass
class _Open:
    """A run between its RunStarted and its RunEnded, as the pump sees it."""

    run_id: int
    rate_hz: float
    rows: int = 0  # rows seen so far


class Pump(threading.Thread):
    """Moves worker messages to the hub and the recorder until `stop()`."""

    def __init__(self, worker: LoopWorker, recorder: Recorder, hub: StreamHub,
                 loop: asyncio.AbstractEventLoop, lifecycle: Lifecycle, *,
                 poll_s: float = 0.02) -> None:
        super().__init__(name="quartercar-pump", daemon=True)
        self.worker = worker
        self.recorder = recorder
        self.hub = hub
        self.loop = loop
        self.poll_s = poll_s
        self.stats: dict[str, Any] = {"rate_hz": None, "ticks": 0, "lateness_p50_ms": None,
                                      "lateness_p99_ms": None, "lateness_max_ms": None,
                                      "overruns": 0}
        self.lifecycle = lifecycle
        self._open: _Open | None = None
        self._stopping = threading.Event()

    def stop(self) -> None:
        self._stopping.set()

    def run(self) -> None:
        while not self._stopping.is_set():
            try:
                messages = self.worker.poll(timeout_s=self.poll_s)
                if not messages and not self.worker.alive:
                    time.sleep(self.poll_s)  # no loop process: poll returns at once
                for message in messages:
                    self._handle(message)
                self._watch_storage(time.monotonic())
            except Exception:  # keep carrying messages: log, never die silently
                log.exception("pump: a message could not be handled")

    # -- the storage trip -----------------------------------------------------------------

    def _watch_storage(self, now: float) -> None:
        failure = self.recorder.check(now)
        run = self._open
        if failure is None or run is None or \
                not self.lifecycle.storage_tripped(run.run_id, failure.reason):
            return
        self.worker.estop()  # actuator to zero at the loop's next tick; the run ends
        index = run.rows
        event = {"index": index, "t": index / run.rate_hz, "kind": "trip",
                 "limit": "storage", "reason": failure.reason}
        self.recorder.add_event(run.run_id, event)
        fields = {k: v for k, v in event.items() if k not in ("index", "kind")}
        self._to_clients(protocol.dumps(protocol.event(run.run_id, index, "trip", **fields)))
        log.error("run %d tripped: %s", run.run_id, failure.reason)

    # -- one message ----------------------------------------------------------------------

    def _handle(self, message: object) -> None:
        # first: a failure the recorder found (and pressed the e-stop for) trips the run
        # before the loop's answer to that press is handled
        self._watch_storage(time.monotonic())
        if isinstance(message, Rows):
            frame = protocol.encode_frame(message.run_id, message.first_index, message.rows)
            self._to_clients(frame)
            self.recorder.append(message.run_id, message.first_index, message.rows)
            if self._open is not None and self._open.run_id == message.run_id:
                self._open.rows = message.first_index + len(message.rows)
        elif isinstance(message, RunStarted):
            self._open = _Open(message.run_id, message.rate_hz)
            self.recorder.mark_running(message.run_id)
            live = self.lifecycle.started(message.run_id)
            info = protocol.RunInfo(message.run_id, live.name if live else "",
                                    RunStatus.RUNNING)
            # the columns the loop sends, which the frames carry
            channels = Channels.of(message.columns)
            text = protocol.run_started(info, list(channels.names), list(channels.units),
                                        message.rate_hz)
            # when tick 0 is due on the host's monotonic clock (time.perf_counter), so that a
            # client on this host can measure each sample's delay from its tick
            text["t0_monotonic_s"] = message.t0_s
            self._to_clients(protocol.dumps(text))
        elif isinstance(message, Event):
            self.recorder.add_event(message.run_id, message.event)
            fields = {k: v for k, v in message.event.items() if k not in ("index", "kind")}
            text = protocol.event(message.run_id, int(message.event["index"]),
                                  str(message.event["kind"]), **fields)
            self._to_clients(protocol.dumps(text))
        elif isinstance(message, LoopStats):
            self.stats = {k: v for k, v in asdict(message).items() if k != "run_id"}
            if message.link is not None:
                self.lifecycle.link_delay(message.run_id, int(message.link["delay_ticks"]))
        elif isinstance(message, RunEnded):
            self._end(message)

    def _end(self, message: RunEnded) -> Ending:
        run = self._open if self._open is not None and \
            self._open.run_id == message.run_id else None
        self._open = None
        ending = self.lifecycle.ended(message.run_id, message.status, message.error,
                                      message.metrics, message.trip)
        if ending.status not in SILENT_ENDS:
            last = max((run.rows if run is not None else 0) - 1, 0)
            t = last / run.rate_hz if run is not None else 0.0
            end = {"index": last, "t": t, "kind": ending.status, "error": ending.error}
            self.recorder.add_event(message.run_id, end)
            text = protocol.event(message.run_id, last, ending.status, error=ending.error)
            self._to_clients(protocol.dumps(text))
        self.recorder.finish(message.run_id, ending.status, ending.metrics, ending.error)
        return ending

    def _to_clients(self, item: bytes | str) -> None:
        self.loop.call_soon_threadsafe(self.hub.broadcast, item)
