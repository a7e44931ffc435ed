"""Runs on disk (SPEC 11): one SQLite database, ``runs.sqlite``, in the data folder.

    runs     one row per run: name, status, error, created_at/started_at/ended_at (ISO 8601
             UTC), n_samples and duration_s recorded so far, scenario, parameters (the rig's
             describe()), metrics and columns as JSON, rate_hz, pace
    events   (run_id, seq): the tick index, t, kind, and the rest of the event as JSON
    samples  (run_id, first_index): n_rows trace rows as one BLOB of little-endian float64,
             row after row; a run's chunks are contiguous from index 0, with no gap

Durability. WAL journal, synchronous=FULL: every call that writes is one transaction,
committed and synced before it returns, so a killed server (SIGKILL, a crash) or a power cut
loses nothing that was committed; the server appends at least every 0.5 s (SPEC 11). FULL
costs about 0.3 ms per append here (NORMAL would save that and risk the commits since the
last checkpoint on a power cut).
On opening, every run left "queued" or "running" becomes "interrupted", its samples kept.

Concurrency. One process owns the folder (an exclusive lock on ``runs.sqlite.lock``; a
second Store on the same folder gets StoreBusyError, since it would mark the first one's
live run interrupted). Inside it, any thread may call any method:

- writes share one connection behind a lock (BEGIN IMMEDIATE ... COMMIT): the writers of one
  process queue here instead of on SQLite's busy timeout;
- reads take a connection from a small pool of idle ones (opening one when none is idle)
  and give it back, each read one short transaction. A pool rather than one connection per
  thread (threading.local) because the server's request threads come and go (anyio's idle
  workers exit), and a per-thread connection would outlive its thread until close().

WAL lets the readers go on while the writer commits. iter_csv() reads the run's sample count
once when called and then streams exactly that prefix, a few blocks at a time, each block in
its own short transaction: committed samples never change, so the prefix is consistent
while the writer appends, and no long read transaction holds back WAL checkpoints while a
slow client downloads.

Storage failure. A write raises sqlite3.Error (e.g. "database or disk is full") or OSError
when the storage fails; `probe(n)` tells whether there is room again and `limit_size` caps
the database (SQLite's own limit, which fails as a full disk does): server/recorder.py uses
them for the storage trip (docs/safety.md §Storage failure).

JSON fields are strict JSON: numpy values become Python ones and non-finite floats null.
"""

from __future__ import annotations

import contextlib
import json
import math
import numbers
import os
import sqlite3
import sys
import threading
from collections.abc import Iterator, Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any, TypeGuard

import numpy as np

from server import tracecsv

DATABASE = "runs.sqlite"
LOCK_FILE = "runs.sqlite.lock"
PROBE_FILE = "probe.tmp"
"""Written and removed by Store.probe."""
SCHEMA_VERSION = 1
"""PRAGMA user_version of the database this module writes; a newer one is refused."""
STATUSES = ("queued", "running", "finished", "stopped", "estopped", "failed", "interrupted")
"""Run statuses, SPEC 7."""
END_STATUSES = ("finished", "stopped", "estopped", "failed", "interrupted")
PACES = ("realtime", "fast")
INTERRUPTED = "the server stopped while the run was going"
CSV_CHUNK_ROWS = 8192
BUSY_TIMEOUT_S = 10.0
"""How long a statement waits for another process's write lock before failing."""
IDLE_READERS = 8
"""Read connections kept open for reuse; more may be open while many threads read."""

_SCHEMA = f"""
CREATE TABLE runs (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    name TEXT NOT NULL,
    status TEXT NOT NULL CHECK (status IN ({", ".join(f"'{s}'" for s in STATUSES)})),
    error TEXT,
    created_at TEXT NOT NULL,
    started_at TEXT,
    ended_at TEXT,
    n_samples INTEGER NOT NULL DEFAULT 0,
    duration_s REAL NOT NULL DEFAULT 0.0,
    scenario TEXT NOT NULL,
    parameters TEXT NOT NULL,
    metrics TEXT,
    columns TEXT NOT NULL,
    rate_hz REAL NOT NULL,
    pace TEXT NOT NULL
);
CREATE TABLE events (
    run_id INTEGER NOT NULL REFERENCES runs (id) ON DELETE CASCADE,
    seq INTEGER NOT NULL,
    "index" INTEGER NOT NULL,
    t REAL NOT NULL,
    kind TEXT NOT NULL,
    data TEXT NOT NULL,
    PRIMARY KEY (run_id, seq)
);
CREATE TABLE samples (
    run_id INTEGER NOT NULL REFERENCES runs (id) ON DELETE CASCADE,
    first_index INTEGER NOT NULL,
    n_rows INTEGER NOT NULL CHECK (n_rows > 0),
    data BLOB NOT NULL,
    PRIMARY KEY (run_id, first_index)
);
PRAGMA user_version = {SCHEMA_VERSION};
"""

_RUN_FIELDS = (
    "id, name, status, error, created_at, started_at, ended_at, n_samples, duration_s, "
    "scenario, parameters, metrics, columns, rate_hz, pace"
)
_LIST_FIELDS = "id, name, status, created_at, duration_s, metrics"


class StoreBusyError(RuntimeError):
    """Another process has the data folder open."""


class UnknownRunError(LookupError):
    """A write named a run id that is not in the store."""

    def __init__(self, run_id: int) -> None:
        super().__init__(f"no run with id {run_id}")
        self.run_id = run_id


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
        self._lock_file = _lock_folder(self.folder / LOCK_FILE)
        self._writer: sqlite3.Connection | None = None
        try:
            self._writer = self._connect()
            mode = self._writer.execute("PRAGMA journal_mode = WAL").fetchone()[0]
            if mode != "wal":
                raise RuntimeError(f"{self.path}: SQLite cannot use WAL here (got {mode!r})")
            self._create_schema()
            self.recovered = self._recover()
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

    def _create_schema(self) -> None:
        with self._write() as db:
            version = db.execute("PRAGMA user_version").fetchone()[0]
            if version > SCHEMA_VERSION:
                raise RuntimeError(
                    f"{self.path} has schema version {version}, newer than this quartercar's "
                    f"{SCHEMA_VERSION}"
                )
            if version == 0:
                for statement in _SCHEMA.split(";"):
                    if statement.strip():
                        db.execute(statement)

    def _recover(self) -> int:
        with self._write() as db:
            cursor = db.execute(
                "UPDATE runs SET status = 'interrupted', error = ? "
                "WHERE status IN ('queued', 'running')",
                (INTERRUPTED,),
            )
            return cursor.rowcount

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
        if not _is_integer(n_bytes) or n_bytes < 0:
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
        scenario: Mapping[str, Any],
        parameters: Mapping[str, Any],
        columns: Sequence[str],
        rate_hz: float,
        pace: str,
    ) -> int:
        """A new run, status "queued"; its id (ids are never reused)."""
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
        if not _is_real(rate_hz) or not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a finite number > 0, got {rate_hz!r}")
        if pace not in PACES:
            raise ValueError(f"pace must be one of {', '.join(PACES)}, got {pace!r}")
        with self._write() as db:
            cursor = db.execute(
                "INSERT INTO runs (name, status, created_at, scenario, parameters, columns, "
                "rate_hz, pace) VALUES (?, 'queued', ?, ?, ?, ?, ?, ?)",
                (name, _now(), _json(scenario), _json(parameters), _json(columns),
                 float(rate_hz), pace),
            )  # fmt: skip
            run_id = cursor.lastrowid
        if run_id is None:  # cannot happen: an INSERT into a rowid table sets it
            raise RuntimeError("SQLite gave no id for the new run")
        return run_id

    def mark_running(self, run_id: int) -> None:
        """queued → running, started_at now."""
        with self._write() as db:
            status = self._status(db, run_id)
            if status != "queued":
                raise ValueError(f"run {run_id} is {status}; only a queued run can start")
            db.execute(
                "UPDATE runs SET status = 'running', started_at = ? WHERE id = ?",
                (_now(), run_id),
            )

    def finish(
        self,
        run_id: int,
        status: str,
        metrics: Mapping[str, Any] | None = None,
        error: str | None = None,
    ) -> None:
        """End a queued or running run with an end status of SPEC 7, ended_at now."""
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
                (status, None if metrics is None else _json(metrics), error, _now(), run_id),
            )

    def add_event(self, run_id: int, event: Mapping[str, Any]) -> int:
        """Store an event {index (tick), t, kind, …}; the other keys are kept as JSON.

        Events keep the order in which they were added; the event's seq number is returned.
        """
        index, t, kind = event.get("index"), event.get("t"), event.get("kind")
        if not _is_integer(index) or index < 0:
            raise ValueError(f"event index must be an integer >= 0, got {index!r}")
        if not _is_real(t) or not math.isfinite(t):
            raise ValueError(f"event t must be a finite number, got {t!r}")
        if not isinstance(kind, str) or not kind:
            raise ValueError(f"event kind must be non-empty text, got {kind!r}")
        data = _json({k: v for k, v in event.items() if k not in ("index", "t", "kind")})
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
        if not _is_integer(first_index) or first_index < 0:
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

    @staticmethod
    def _status(db: sqlite3.Connection, run_id: int) -> str:
        found = db.execute("SELECT status FROM runs WHERE id = ?", (run_id,)).fetchone()
        if found is None:
            raise UnknownRunError(run_id)
        status: str = found[0]
        return status

    # --- reads ---------------------------------------------------------------------------

    def get_run(self, run_id: int) -> dict[str, Any] | None:
        """The run with its events in order, or None. duration_s = (n_samples − 1) / rate_hz:
        the t of the last row recorded so far (t = index / rate_hz)."""
        with self._read() as db:
            found = db.execute(f"SELECT {_RUN_FIELDS} FROM runs WHERE id = ?", (run_id,))
            row = found.fetchone()
            if row is None:
                return None
            events = db.execute(
                'SELECT "index", t, kind, data FROM events WHERE run_id = ? ORDER BY seq',
                (run_id,),
            ).fetchall()
        names = [name.strip() for name in _RUN_FIELDS.split(",")]
        run = dict(zip(names, row, strict=True))
        for field in ("scenario", "parameters", "metrics", "columns"):
            if run[field] is not None:
                run[field] = json.loads(run[field])
        run["events"] = [
            {"index": index, "t": t, "kind": kind, **json.loads(data)}
            for index, t, kind, data in events
        ]
        return run

    def list_runs(self, limit: int = 200) -> list[dict[str, Any]]:
        """Up to ``limit`` runs, newest first: id, name, status, created_at, duration_s,
        metrics."""
        if not _is_integer(limit) or limit < 1:
            raise ValueError(f"limit must be an integer >= 1, got {limit!r}")
        with self._read() as db:
            rows = db.execute(
                f"SELECT {_LIST_FIELDS} FROM runs ORDER BY id DESC LIMIT ?", (int(limit),)
            ).fetchall()
        return [
            {
                "id": run_id,
                "name": name,
                "status": status,
                "created_at": created_at,
                "duration_s": duration_s,
                "metrics": None if metrics is None else json.loads(metrics),
            }
            for run_id, name, status, created_at, duration_s, metrics in rows
        ]

    def sample_count(self, run_id: int) -> int:
        """Rows stored for the run so far; 0 for an unknown run."""
        with self._read() as db:
            found = db.execute("SELECT n_samples FROM runs WHERE id = ?", (run_id,)).fetchone()
        return 0 if found is None else int(found[0])

    def read_samples(self, run_id: int, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Rows start … stop − 1 (stop clipped to what is stored) as (n, len(columns)) float64;
        an unknown run gives shape (0, 0)."""
        if not _is_integer(start) or start < 0:
            raise ValueError(f"start must be an integer >= 0, got {start!r}")
        if stop is not None and (not _is_integer(stop) or stop < 0):
            raise ValueError(f"stop must be an integer >= 0 or None, got {stop!r}")
        with self._read() as db:
            found = db.execute(
                "SELECT n_samples, columns FROM runs WHERE id = ?", (run_id,)
            ).fetchone()
            if found is None:
                return np.empty((0, 0))
            stored, width = found[0], len(json.loads(found[1]))
            stop = stored if stop is None else min(stop, stored)
            if start >= stop:
                return np.empty((0, width))
            first = db.execute(
                "SELECT MAX(first_index) FROM samples WHERE run_id = ? AND first_index <= ?",
                (run_id, start),
            ).fetchone()[0]
            parts = [
                block[max(start - at, 0) : stop - at]
                for at, block in _blocks(db, run_id, first or 0, stop, width)
            ]
        out = np.concatenate(parts, dtype=np.float64) if parts else np.empty((0, width))
        if len(out) != stop - start:
            raise RuntimeError(f"run {run_id}: rows {start}…{stop - 1} are not all stored")
        return out

    def iter_csv(self, run_id: int, chunk_rows: int = CSV_CHUNK_ROWS) -> Iterator[str]:
        """The run's trace as CSV text pieces (server/tracecsv.py): the header, then the rows
        recorded when this is called, about ``chunk_rows`` rows a piece (whole stored chunks:
        at most chunk_rows plus one stored chunk in memory). Nothing for an unknown run."""
        if not _is_integer(chunk_rows) or chunk_rows < 1:
            raise ValueError(f"chunk_rows must be an integer >= 1, got {chunk_rows!r}")
        with self._read() as db:
            found = db.execute(
                "SELECT n_samples, columns FROM runs WHERE id = ?", (run_id,)
            ).fetchone()
        if found is None:
            return iter(())
        return self._csv_pieces(run_id, found[0], json.loads(found[1]), int(chunk_rows))

    def _csv_pieces(
        self, run_id: int, stored: int, columns: list[str], chunk_rows: int
    ) -> Iterator[str]:
        yield tracecsv.header_line(columns)
        at = 0  # always the first index of a stored chunk: chunks are read whole
        while at < stored:
            with self._read() as db:
                blocks = list(_blocks(db, run_id, at, min(at + chunk_rows, stored), len(columns)))
            if not blocks or blocks[0][0] != at:
                raise RuntimeError(f"run {run_id}: the samples from index {at} are missing")
            at = blocks[-1][0] + len(blocks[-1][1])
            yield tracecsv.format_rows(np.concatenate([b for _, b in blocks]))


def _blocks(
    db: sqlite3.Connection, run_id: int, first: int, stop: int, width: int
) -> Iterator[tuple[int, np.ndarray]]:
    """(first_index, rows) of the stored chunks that start in [first, stop), in order."""
    cursor = db.execute(
        "SELECT first_index, n_rows, data FROM samples "
        "WHERE run_id = ? AND first_index >= ? AND first_index < ? ORDER BY first_index",
        (run_id, first, stop),
    )
    for at, n, blob in cursor:
        yield at, np.frombuffer(blob, dtype="<f8").reshape(n, width)


def _lock_folder(path: Path) -> IO[bytes] | None:
    """An open lock file holding an exclusive lock on the data folder (POSIX; released when
    closed or when the process dies, SIGKILL included). None where flock does not exist."""
    if sys.platform == "win32":
        return None
    import fcntl

    handle = open(path, "ab")  # noqa: SIM115 (kept open while the store is)
    try:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.close()
        raise StoreBusyError(
            f"the data folder {path.parent} is in use by another quartercar process"
        ) from None
    except BaseException:
        handle.close()
        raise
    return handle


def _now() -> str:
    """The current time, ISO 8601 UTC to the millisecond: 2024-05-01T12:00:00.123Z."""
    return datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _is_integer(value: object) -> TypeGuard[int]:
    """An int or numpy integer, not a bool."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool | np.bool_)


def _is_real(value: object) -> TypeGuard[float]:
    """A real number (int, float or numpy), not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)


def _json(value: object) -> str:
    return json.dumps(_plain(value), allow_nan=False, ensure_ascii=False, separators=(",", ":"))


def _plain(value: object) -> object:
    """``value`` with numpy scalars and arrays as Python values, non-finite floats as None."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {key: _plain(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(item) for item in value]
    return value
