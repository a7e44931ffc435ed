"""The run store's database (server.store): its tables, the migrations from older versions,
the recovery of runs a crash left live, and the lock on the data folder
(docs/design/run-lifecycle.md §Storage, docs/storage.md).

    runs     one row per run: name, status, error, created_at/started_at/ended_at (ISO 8601
             UTC), n_samples and duration_s recorded so far, scenario, parameters (the rig's
             describe()), metrics and columns as JSON, rate_hz, pace; since version 3 also
             notes (the operator's text), controller (the scenario's controller kind) and
             gains (server.storevalues.gains_of the scenario, JSON), indexed on status,
             controller and created_at for the list's filters
    events   (run_id, seq): the tick index, t, kind, and the rest of the event as JSON
    samples  (run_id, first_index): n_rows trace rows as one BLOB of little-endian float64,
             row after row; a run's chunks are contiguous from index 0, with no gap

Versions (PRAGMA user_version): 1, the first; 2 adds the status `tripped` to the runs'
CHECK; 3 adds the columns notes, controller and gains and the list's indexes. An older
database is migrated on opening, step by step in one transaction (version 1: the runs table
rebuilt, every row kept, its limit trips stay `estopped` with their `trip` event; version 2:
the columns added, controller and gains filled from each run's stored scenario); a newer one
is refused. A new database is made as version 2 and then takes the same step to 3, so a new
and a migrated database have the very same tables.
"""

from __future__ import annotations

import json
import sqlite3
import sys
from pathlib import Path
from typing import IO

from server.runstatus import INTERRUPTED_ERROR, LIVE_STATUSES, RunStatus
from server.storevalues import gains_of, to_json

DATABASE = "runs.sqlite"
LOCK_FILE = "runs.sqlite.lock"
SCHEMA_VERSION = 3
"""PRAGMA user_version of the database this module writes; a newer one is refused."""
STATUSES: tuple[str, ...] = tuple(RunStatus)
"""Run statuses (docs/api.md §Run statuses), the database's CHECK."""


def runs_table(name: str, statuses: tuple[str, ...] = STATUSES) -> str:
    """CREATE TABLE of the version-2 runs table under `name`, allowing `statuses` (version 3
    adds its columns with V3_COLUMNS)."""
    allowed = ", ".join(f"'{s}'" for s in statuses)
    return f"""CREATE TABLE {name} (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    name TEXT NOT NULL,
    status TEXT NOT NULL CHECK (status IN ({allowed})),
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
)"""


TABLES = (
    runs_table("runs"),
    """CREATE TABLE events (
    run_id INTEGER NOT NULL REFERENCES runs (id) ON DELETE CASCADE,
    seq INTEGER NOT NULL,
    "index" INTEGER NOT NULL,
    t REAL NOT NULL,
    kind TEXT NOT NULL,
    data TEXT NOT NULL,
    PRIMARY KEY (run_id, seq)
)""",
    """CREATE TABLE samples (
    run_id INTEGER NOT NULL REFERENCES runs (id) ON DELETE CASCADE,
    first_index INTEGER NOT NULL,
    n_rows INTEGER NOT NULL CHECK (n_rows > 0),
    data BLOB NOT NULL,
    PRIMARY KEY (run_id, first_index)
)""",
)


V3_COLUMNS = (
    "ALTER TABLE runs ADD COLUMN notes TEXT NOT NULL DEFAULT ''",
    "ALTER TABLE runs ADD COLUMN controller TEXT NOT NULL DEFAULT ''",
    "ALTER TABLE runs ADD COLUMN gains TEXT NOT NULL DEFAULT '{}'",
)
V3_INDEXES = (
    "CREATE INDEX runs_by_status ON runs (status, id)",
    "CREATE INDEX runs_by_controller ON runs (controller, id)",
    "CREATE INDEX runs_by_created ON runs (created_at)",
)


def prepare(db: sqlite3.Connection, path: Path) -> None:
    """Create the tables in a new database, or migrate an older one to SCHEMA_VERSION;
    RuntimeError for a newer one. `db` is in autocommit mode with no transaction open:
    foreign keys are off while a table is rebuilt (else dropping the old runs table would
    delete every event and sample) and on again after."""
    db.execute("PRAGMA foreign_keys = OFF")
    try:
        db.execute("BEGIN IMMEDIATE")
        try:
            version = int(db.execute("PRAGMA user_version").fetchone()[0])
            if version > SCHEMA_VERSION:
                raise RuntimeError(
                    f"{path} has schema version {version}, newer than this quartercar's "
                    f"{SCHEMA_VERSION}")
            if version == 0:
                for statement in TABLES:
                    db.execute(statement)
            if version == 1:
                _add_tripped(db)
            if version < 3:
                _add_notes_and_filters(db)
            if version != SCHEMA_VERSION:
                broken = db.execute("PRAGMA foreign_key_check").fetchall()
                if broken:
                    raise RuntimeError(f"{path}: migrating left rows without their run: "
                                       f"{broken[:5]}")
                db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
            db.execute("COMMIT")
        except BaseException:
            if db.in_transaction:
                db.execute("ROLLBACK")
            raise
    finally:
        db.execute("PRAGMA foreign_keys = ON")


def _add_tripped(db: sqlite3.Connection) -> None:
    """Version 1 → 2: the runs table rebuilt with `tripped` allowed (SQLite cannot change a
    CHECK in place), every row and the id counter kept."""
    seq = db.execute("SELECT seq FROM sqlite_sequence WHERE name = 'runs'").fetchone()
    db.execute(runs_table("runs_v2"))
    db.execute("INSERT INTO runs_v2 SELECT * FROM runs")
    db.execute("DROP TABLE runs")
    db.execute("ALTER TABLE runs_v2 RENAME TO runs")
    if seq is not None:  # ids are never reused, also after a migration
        db.execute("DELETE FROM sqlite_sequence WHERE name = 'runs'")
        db.execute("INSERT INTO sqlite_sequence (name, seq) VALUES ('runs', ?)", (seq[0],))


def _add_notes_and_filters(db: sqlite3.Connection) -> None:
    """Version 2 → 3: the columns notes (''), controller and gains added; each stored run's
    controller kind read from its scenario JSON, its gains summary computed from it; the
    indexes of the list's filters."""
    for statement in V3_COLUMNS:
        db.execute(statement)
    db.execute("UPDATE runs SET controller = COALESCE(CASE WHEN json_valid(scenario) THEN "
               "json_extract(scenario, '$.controller.kind') END, '')")
    rows = db.execute("SELECT id, scenario FROM runs").fetchall()
    for run_id, scenario in rows:
        try:
            mapping = json.loads(scenario)
        except ValueError:  # not written by quartercar: no gains to tell
            mapping = {}
        db.execute("UPDATE runs SET gains = ? WHERE id = ?", (to_json(gains_of(mapping)), run_id))
    for statement in V3_INDEXES:
        db.execute(statement)


def recover(db: sqlite3.Connection) -> int:
    """Mark every run left live (queued, running) interrupted, in the open write
    transaction; how many."""
    live = ", ".join(f"'{s}'" for s in LIVE_STATUSES)
    cursor = db.execute(
        f"UPDATE runs SET status = ?, error = ? WHERE status IN ({live})",
        (RunStatus.INTERRUPTED, INTERRUPTED_ERROR))
    return cursor.rowcount


class StoreBusyError(RuntimeError):
    """Another process has the data folder open."""


def lock_folder(path: Path) -> IO[bytes] | None:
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
