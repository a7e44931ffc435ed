"""The pump: one thread that carries the loop's messages to the store and the stream.

    loop process --(Rows, Event, LoopStats, RunEnded)--> pump thread --> Store (SQLite)
                                                                     \\-> StreamHub (event loop)

Rows are encoded to one QCS1 frame each (once, for every client) and queued for the store,
which is written at most every `commit_interval_s` (0.5 s, SPEC 11), so a crash loses at most
that much. The pump never blocks the loop process: the loop only ever sends, and a slow
store or stream only makes the pump fall behind, never the rig.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

import numpy as np

from server import protocol
from server.hub import StreamHub
from server.store import Store
from server.worker import Event, LoopStats, LoopWorker, Rows, RunEnded, RunStarted

log = logging.getLogger("quartercar.pump")


class Pump(threading.Thread):
    """Moves worker messages to the store and the hub until `stop()`."""

    def __init__(self, worker: LoopWorker, store: Store, hub: StreamHub,
                 loop: asyncio.AbstractEventLoop, *, commit_interval_s: float = 0.5) -> None:
        super().__init__(name="quartercar-pump", daemon=True)
        self.worker = worker
        self.store = store
        self.hub = hub
        self.loop = loop
        self.commit_interval_s = commit_interval_s
        self.stats: dict[str, Any] = {"rate_hz": None, "ticks": 0, "lateness_p50_ms": None,
                                      "lateness_p99_ms": None, "lateness_max_ms": None,
                                      "overruns": 0}
        self.listeners: list[Callable[[object], None]] = []
        self.shutting_down = False  # set by the rig as the server stops
        self._pending: list[Rows] = []
        self._last_commit = time.monotonic()
        self._stopping = threading.Event()

    def stop(self) -> None:
        self._stopping.set()

    def run(self) -> None:
        while not self._stopping.is_set():
            try:
                messages = self.worker.poll(timeout_s=0.02)
                if not messages and not self.worker.alive:
                    time.sleep(0.1)  # the loop process is gone: poll returns at once; don't spin
                for message in messages:
                    self._handle(message)
                if self._pending and time.monotonic() - self._last_commit >= \
                        self.commit_interval_s:
                    self._commit()
            except Exception:  # keep carrying messages: log, never die silently
                log.exception("pump: a message could not be handled")
        self._commit()

    # -- one message ----------------------------------------------------------------------

    def _handle(self, message: object) -> None:
        if isinstance(message, Rows):
            self._pending.append(message)
            frame = protocol.encode_frame(message.run_id, message.first_index, message.rows)
            self._to_clients(frame)
        elif isinstance(message, RunStarted):
            self.store.mark_running(message.run_id)
            run = self.store.get_run(message.run_id)
            info = protocol.RunInfo(message.run_id, run["name"] if run else "", "running")
            from sim.rigloop import RIG_UNITS

            columns = list(message.columns)
            text = protocol.run_started(info, columns, [RIG_UNITS[c] for c in columns],
                                        message.rate_hz)
            # when tick 0 is due on the host's monotonic clock (time.perf_counter), so that a
            # client on this host can measure each sample's delay from its tick
            text["t0_monotonic_s"] = message.t0_s
            self._to_clients(protocol.dumps(text))
        elif isinstance(message, Event):
            self._commit()
            self.store.add_event(message.run_id, message.event)
            fields = {k: v for k, v in message.event.items() if k not in ("index", "kind")}
            text = protocol.event(message.run_id, int(message.event["index"]),
                                  str(message.event["kind"]), **fields)
            self._to_clients(protocol.dumps(text))
        elif isinstance(message, LoopStats):
            self.stats = {k: v for k, v in asdict(message).items() if k != "run_id"}
        elif isinstance(message, RunEnded):
            self._commit()
            if self.shutting_down and message.status == "stopped":
                message = RunEnded(message.run_id, "interrupted", message.metrics,
                                   "the server stopped while the run was going", message.trip)
            # an estop or trip event has been sent already; an interrupted run has none
            if message.status not in ("estopped", "interrupted"):
                last = max(self.store.sample_count(message.run_id) - 1, 0)
                run = self.store.get_run(message.run_id) or {}
                t = last / run["rate_hz"] if run.get("rate_hz") else 0.0
                end = {"index": last, "t": t, "kind": message.status, "error": message.error}
                self.store.add_event(message.run_id, end)
                text = protocol.event(message.run_id, last, message.status,
                                      error=message.error)
                self._to_clients(protocol.dumps(text))
            self.store.finish(message.run_id, message.status, message.metrics, message.error)
        for listener in self.listeners:
            listener(message)

    def _commit(self) -> None:
        """Write the pending frames, one transaction per run's contiguous block."""
        start = 0
        pending = self._pending
        for end in range(1, len(pending) + 1):
            if end == len(pending) or pending[end].run_id != pending[start].run_id:
                block = [r.rows for r in pending[start:end]]
                self.store.append_samples(pending[start].run_id, pending[start].first_index,
                                          np.concatenate(block) if len(block) > 1 else block[0])
                start = end
        pending.clear()
        self._last_commit = time.monotonic()

    def _to_clients(self, item: bytes | str) -> None:
        self.loop.call_soon_threadsafe(self.hub.broadcast, item)
