"""Runs on disk (docs/storage.md): one SQLite database, ``runs.sqlite``, in the data folder;
its tables and versions are server.storeschema's, its reads server.storereads', the
operator's edits (name, notes, delete) server.storeedits'.

Every call that writes is one transaction, committed and synced before it returns (WAL,
synchronous=FULL); on opening, every run left "queued" or "running" becomes "interrupted",
its samples kept. One process owns the folder (StoreBusyError for a second Store on it);
inside it any thread may call any method. Why, and what a crash loses:
docs/design/run-lifecycle.md §Storage.

A write raises sqlite3.Error (e.g. "database or disk is full") or OSError when the storage
fails; `probe(n)` tells whether there is room again and `limit_size` caps the database
(SQLite's own limit, which fails as a full disk does): server/recorder.py uses them for the
storage trip (docs/safety.md §Storage failure).

JSON fields are strict JSON: numpy values become Python ones and non-finite floats null.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sqlite3
import threading
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from server import storeedits, storereads, tracecsv
from server.runstatus import END_STATUSES, INTERRUPTED_ERROR, Pace, RunStatus
from server.storeedits import RunIsLiveError, UnknownRunError
from server.storereads import casefold, run_filter
from server.storeschema import (
    DATABASE,
    LOCK_FILE,
    SCHEMA_VERSION,
    STATUSES,
    StoreBusyError,
    lock_folder,
    prepare,
    recover,
)
from server.storevalues import controller_of, gains_of, is_integer, is_real, now_iso, to_json
from sim.errors import ParameterError
from sim.scenario import Scenario

__all__ = ["DATABASE", "END_STATUSES", "INTERRUPTED", "LOCK_FILE", "PACES", "PROBE_FILE",
           "SCHEMA_VERSION", "STATUSES", "RunIsLiveError", "Store", "StoreBusyError",
           "UnknownRunError"]

PROBE_FILE = "probe.tmp"
"""Written and removed by Store.probe."""
PACES: tuple[str, ...] = tuple(Pace)
INTERRUPTED = INTERRUPTED_ERROR
CSV_CHUNK_ROWS = 8192
BUSY_TIMEOUT_S = 10.0
"""How long a statement waits for another process's write lock before failing."""
IDLE_READERS = 8
"""Read connections kept open for reuse; more may be open while many threads read."""


class Store:
    """The runs of one data folder; see the module docstring for the guarantees.

    Writes take validated arguments and raise ValueError for a writer's mistake (a bad
    status, a gap in the samples, a second end), UnknownRunError for an id not stored.
    Reads of an unknown id give None, 0 or nothing.
    """

    recovered: int
    """How many runs opening this store marked "interrupted"."""

    def __init__(self, folder: str | os.PathLike[str]) -> None:
        self.folder = Path(folder)
        self.path = self.folder / DATABASE
        self.folder.mkdir(parents=True, exist_ok=True)
        self._write_lock = threading.Lock()
        self._pool_lock = threading.Lock()
        self._idle: list[sqlite3.Connection] = []
        self._closed = False
        self._lock_file = lock_folder(self.folder / LOCK_FILE)
        self._writer: sqlite3.Connection | None = None
        try:
            self._writer = self._connect()
            mode = self._writer.execute("PRAGMA journal_mode = WAL").fetchone()[0]
            if mode != "wal":
                raise RuntimeError(f"{self.path}: SQLite cannot use WAL here (got {mode!r})")
            prepare(self._writer, self.path)
            with self._write() as db:
                self.recovered = recover(db)
        except BaseException:
            self.close()
            raise

    # --- connections and transactions ----------------------------------------------------

    def _connect(self) -> sqlite3.Connection:
        db = sqlite3.connect(
            self.path, timeout=BUSY_TIMEOUT_S, isolation_level=None, check_same_thread=False
        )
        db.execute("PRAGMA synchronous = FULL")
        db.execute("PRAGMA foreign_keys = ON")
        db.create_function("casefold", 1, casefold, deterministic=True)  # the name filter
        return db

    @contextlib.contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        """One write transaction on the shared write connection, committed on leaving."""
        with self._write_lock:
            db = self._writer
            if db is None:
                raise RuntimeError("the store is closed")
            db.execute("BEGIN IMMEDIATE")
            try:
                yield db
                db.execute("COMMIT")
            except BaseException:
                if db.in_transaction:
                    db.execute("ROLLBACK")
                raise

    @contextlib.contextmanager
    def _read(self) -> Iterator[sqlite3.Connection]:
        """One read transaction (one snapshot) on a pooled connection."""
        with self._pool_lock:
            if self._closed:
                raise RuntimeError("the store is closed")
            db = self._idle.pop() if self._idle else None
        if db is None:
            db = self._connect()
        try:
            db.execute("BEGIN")
            yield db
            db.execute("COMMIT")
        except BaseException:
            db.close()
            raise
        with self._pool_lock:
            if not self._closed and len(self._idle) < IDLE_READERS:
                self._idle.append(db)
                return
        db.close()

    def size_bytes(self) -> int:
        """The database's size now (pages × page size, the WAL's pages included)."""
        with self._read() as db:
            pages = int(db.execute("PRAGMA page_count").fetchone()[0])
            return pages * int(db.execute("PRAGMA page_size").fetchone()[0])

    def limit_size(self, max_bytes: int) -> None:
        """Cap the database at about ``max_bytes`` from now on (SQLite's max_page_count on
        the writing connection: whole pages, never below its current size); a write beyond
        fails as on a full disk, "database or disk is full"."""
        with self._write_lock:
            db = self._writer
            if db is None:
                raise RuntimeError("the store is closed")
            page = int(db.execute("PRAGMA page_size").fetchone()[0])
            db.execute(f"PRAGMA max_page_count = {max(1, int(max_bytes) // page)}")

    def probe(self, n_bytes: int) -> None:
        """Raise (sqlite3.Error or OSError) unless the store has room for ``n_bytes`` more
        now, both in the folder's file system (a file of that size is written, synced and
        removed) and in the database (a row of that size is inserted and rolled back).
        Writes nothing that stays."""
        if not is_integer(n_bytes) or n_bytes < 0:
            raise ValueError(f"n_bytes must be an integer >= 0, got {n_bytes!r}")
        path = self.folder / PROBE_FILE
        try:
            with open(path, "wb") as f:
                f.write(bytes(n_bytes))
                f.flush()
                os.fsync(f.fileno())
        finally:
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
        with self._write_lock:
            db = self._writer
            if db is None:
                raise RuntimeError("the store is closed")
            db.execute("BEGIN IMMEDIATE")
            try:
                db.execute(
                    "INSERT INTO runs (name, status, created_at, scenario, parameters, columns, "
                    "rate_hz, pace) VALUES ('probe', 'queued', '', ?, '{}', '[]', 1, 'fast')",
                    ("x" * n_bytes,),
                )
            finally:
                if db.in_transaction:
                    db.execute("ROLLBACK")

    def close(self) -> None:
        """Close every connection and release the folder; further calls raise RuntimeError.

        Call it when no other thread uses the store any more. Calling it again does nothing.
        """
        with self._write_lock:
            if self._writer is not None:
                self._writer.close()
                self._writer = None
        with self._pool_lock:
            self._closed = True
            idle, self._idle = self._idle, []
        for db in idle:
            db.close()
        if self._lock_file is not None:
            self._lock_file.close()
            self._lock_file = None

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- writes --------------------------------------------------------------------------

    def create_run(
        self,
        name: str,
        scenario: Scenario | Mapping[str, Any],
        parameters: Mapping[str, Any],
        columns: Sequence[str],
        rate_hz: float,
        pace: str,
    ) -> int:
        """A new run, status "queued"; its id (ids are never reused). A validated Scenario
        is stored as its mapping (Scenario.to_mapping)."""
        if isinstance(scenario, Scenario):
            scenario = scenario.to_mapping()
        if not isinstance(name, str):
            raise ValueError(f"name must be text, got {type(name).__name__}")
        for field, value in (("scenario", scenario), ("parameters", parameters)):
            if not isinstance(value, Mapping):
                raise ValueError(f"{field} must be a mapping, got {type(value).__name__}")
        columns = [] if isinstance(columns, str) else list(columns)
        if not columns or not all(isinstance(c, str) for c in columns):
            raise ValueError("columns must be a non-empty sequence of names")
        if len(set(columns)) != len(columns):
            raise ValueError(f"columns must be distinct, got {columns}")
        tracecsv.header_line(columns)  # refuses names that cannot head a CSV column
        if not is_real(rate_hz) or not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a finite number > 0, got {rate_hz!r}")
        if pace not in PACES:
            raise ValueError(f"pace must be one of {', '.join(PACES)}, got {pace!r}")
        with self._write() as db:
            cursor = db.execute(
                "INSERT INTO runs (name, status, created_at, scenario, parameters, columns, "
                "rate_hz, pace, controller, gains) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (name, RunStatus.QUEUED, now_iso(), to_json(scenario), to_json(parameters),
                 to_json(columns), float(rate_hz), pace, controller_of(scenario),
                 to_json(gains_of(scenario))),
            )  # fmt: skip
            run_id = cursor.lastrowid
        if run_id is None:  # cannot happen: an INSERT into a rowid table sets it
            raise RuntimeError("SQLite gave no id for the new run")
        return run_id

    def mark_running(self, run_id: int) -> None:
        """queued → running, started_at now."""
        with self._write() as db:
            status = self._status(db, run_id)
            if status != RunStatus.QUEUED:
                raise ValueError(f"run {run_id} is {status}; only a queued run can start")
            db.execute(
                "UPDATE runs SET status = ?, started_at = ? WHERE id = ?",
                (RunStatus.RUNNING, now_iso(), run_id),
            )

    def finish(
        self,
        run_id: int,
        status: str,
        metrics: Mapping[str, Any] | None = None,
        error: str | None = None,
    ) -> None:
        """End a queued or running run with an end status (docs/api.md §Run statuses),
        ended_at now."""
        if status not in STATUSES:
            raise ValueError(f"status must be one of {', '.join(STATUSES)}, got {status!r}")
        if status not in END_STATUSES:
            raise ValueError(f"a run ends as one of {', '.join(END_STATUSES)}, not {status!r}")
        if metrics is not None and not isinstance(metrics, Mapping):
            raise ValueError(f"metrics must be a mapping or None, got {type(metrics).__name__}")
        if error is not None and not isinstance(error, str):
            raise ValueError(f"error must be text or None, got {type(error).__name__}")
        with self._write() as db:
            current = self._status(db, run_id)
            if current in END_STATUSES:
                raise ValueError(f"run {run_id} has already ended ({current})")
            db.execute(
                "UPDATE runs SET status = ?, metrics = ?, error = ?, ended_at = ? WHERE id = ?",
                (status, None if metrics is None else to_json(metrics), error, now_iso(), run_id),
            )

    def add_event(self, run_id: int, event: Mapping[str, Any]) -> int:
        """Store an event {index (tick), t, kind, …}; the other keys are kept as JSON.

        Events keep the order in which they were added; the event's seq number is returned.
        """
        index, t, kind = event.get("index"), event.get("t"), event.get("kind")
        if not is_integer(index) or index < 0:
            raise ValueError(f"event index must be an integer >= 0, got {index!r}")
        if not is_real(t) or not math.isfinite(t):
            raise ValueError(f"event t must be a finite number, got {t!r}")
        if not isinstance(kind, str) or not kind:
            raise ValueError(f"event kind must be non-empty text, got {kind!r}")
        data = to_json({k: v for k, v in event.items() if k not in ("index", "t", "kind")})
        with self._write() as db:
            self._status(db, run_id)
            seq: int = db.execute(
                "SELECT COALESCE(MAX(seq) + 1, 0) FROM events WHERE run_id = ?", (run_id,)
            ).fetchone()[0]
            db.execute(
                'INSERT INTO events (run_id, seq, "index", t, kind, data) '
                "VALUES (?, ?, ?, ?, ?, ?)",
                (run_id, seq, int(index), float(t), kind, data),
            )
        return seq

    def append_samples(self, run_id: int, first_index: int, rows: np.ndarray) -> None:
        """Store ``rows`` (n, len(columns)) as ticks first_index … first_index + n − 1.

        first_index must be the number of rows stored so far and the run must not have
        ended (ValueError otherwise: a writer's bug must not corrupt a run). n = 0 stores
        nothing.
        """
        if not is_integer(first_index) or first_index < 0:
            raise ValueError(f"first_index must be an integer >= 0, got {first_index!r}")
        if not isinstance(rows, np.ndarray) or rows.ndim != 2 or rows.dtype.kind not in "fiu":
            raise ValueError("rows must be a two-dimensional array of real numbers")
        with self._write() as db:
            found = db.execute(
                "SELECT status, n_samples, columns, rate_hz FROM runs WHERE id = ?", (run_id,)
            ).fetchone()
            if found is None:
                raise UnknownRunError(run_id)
            status, stored, columns, rate_hz = found
            width = len(json.loads(columns))
            if rows.shape[1] != width:
                raise ValueError(
                    f"run {run_id} has {width} columns, got rows of shape {rows.shape}"
                )
            if status in END_STATUSES:
                raise ValueError(f"run {run_id} has ended ({status}); it takes no more samples")
            if first_index != stored:
                raise ValueError(
                    f"run {run_id} has {stored} rows: samples continue at index {stored}, "
                    f"got first_index {first_index}"
                )
            n = len(rows)
            if n == 0:
                return
            blob = np.ascontiguousarray(rows, dtype="<f8").tobytes()
            db.execute(
                "INSERT INTO samples (run_id, first_index, n_rows, data) VALUES (?, ?, ?, ?)",
                (run_id, stored, n, blob),
            )
            db.execute(
                "UPDATE runs SET n_samples = ?, duration_s = ? WHERE id = ?",
                (stored + n, (stored + n - 1) / rate_hz, run_id),
            )

    _status = staticmethod(storeedits.status_of)

    def annotate(self, run_id: int, name: str | None = None, notes: str | None = None) -> None:
        """A new name (1 to 200 characters) and/or notes (up to 10000) for any run, also a
        live one (server.storeedits; ParameterError naming the field)."""
        with self._write() as db:
            storeedits.annotate(db, run_id, name, notes)

    def rename(self, run_id: int, name: str) -> None:
        self.annotate(run_id, name=name)

    def set_notes(self, run_id: int, notes: str) -> None:
        self.annotate(run_id, notes=notes)

    def delete_run(self, run_id: int) -> None:
        """Delete an ended run with its events and samples; RunIsLiveError while it is queued
        or running, UnknownRunError for an unknown id."""
        with self._write() as db:
            storeedits.delete_run(db, run_id)

    # --- reads ---------------------------------------------------------------------------

    def get_run(self, run_id: int) -> dict[str, Any] | None:
        """The run with its events in order, or None. duration_s = (n_samples − 1) / rate_hz:
        the t of the last row recorded so far (t = index / rate_hz)."""
        with self._read() as db:
            return storereads.get_run(db, run_id)

    def list_runs(self, limit: int = 200, offset: int = 0, name: str | None = None,
                  status: str | None = None, controller: str | None = None,
                  since: str | None = None, until: str | None = None) -> list[dict[str, Any]]:
        """Up to ``limit`` runs matching the filters, newest first, after skipping ``offset``:
        id, name, status, created_at, duration_s, metrics, notes, controller, gains.

        Filters (None: any): name a case-insensitive substring; status one of STATUSES;
        controller a kind (sim.controller.CONTROLLER_KINDS); created since ≤ t < until, ISO
        8601 dates or date-times (UTC without a zone). A bad one is a ParameterError naming
        it."""
        if not is_integer(limit) or limit < 1:
            raise ValueError(f"limit must be an integer >= 1, got {limit!r}")
        if not is_integer(offset) or offset < 0:
            raise ParameterError("offset", f"must be an integer >= 0, got {offset!r}")
        where = run_filter(name, status, controller, since, until)
        with self._read() as db:
            return storereads.list_runs(db, limit, offset, where)

    def count_runs(self, name: str | None = None, status: str | None = None,
                   controller: str | None = None, since: str | None = None,
                   until: str | None = None) -> int:
        """How many runs match the filters of list_runs."""
        where = run_filter(name, status, controller, since, until)
        with self._read() as db:
            return storereads.count_runs(db, where)

    def sample_count(self, run_id: int) -> int:
        """Rows stored for the run so far; 0 for an unknown run."""
        with self._read() as db:
            return storereads.sample_count(db, run_id)

    def read_samples(self, run_id: int, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Rows start … stop − 1 (stop clipped to what is stored) as (n, len(columns)) float64;
        an unknown run gives shape (0, 0)."""
        if not is_integer(start) or start < 0:
            raise ValueError(f"start must be an integer >= 0, got {start!r}")
        if stop is not None and (not is_integer(stop) or stop < 0):
            raise ValueError(f"stop must be an integer >= 0 or None, got {stop!r}")
        with self._read() as db:
            return storereads.read_samples(db, run_id, start, stop)

    def iter_csv(self, run_id: int, chunk_rows: int = CSV_CHUNK_ROWS) -> Iterator[str]:
        """The run's trace as CSV text pieces (server/tracecsv.py): the header, then the rows
        recorded when this is called, about ``chunk_rows`` rows a piece (whole stored chunks:
        at most chunk_rows plus one stored chunk in memory). Nothing for an unknown run."""
        if not is_integer(chunk_rows) or chunk_rows < 1:
            raise ValueError(f"chunk_rows must be an integer >= 1, got {chunk_rows!r}")
        with self._read() as db:
            shape = storereads.stored_shape(db, run_id)
        if shape is None:
            return iter(())
        return storereads.csv_pieces(self._read, run_id, shape[0], shape[1], int(chunk_rows))

