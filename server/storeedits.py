"""The operator's edits of stored runs (server.store): a new name, notes, deleting a run.

Each function runs inside the store's own write transaction (Store._write: the one write
connection, its size cap, rolled back on any error) and is given that connection. Names and
notes are checked here (ParameterError, a ValueError naming the field): a name is a text of
1 to MAX_NAME_CHARS characters without control characters, as a scenario's name
(docs/physics.md §15); notes are 0 to MAX_NOTES_CHARS characters, line breaks and tabs
allowed, no other control character and no lone surrogate. Deleting a run removes its events
and samples with it (the tables' ON DELETE CASCADE, which needs PRAGMA foreign_keys = ON:
checked before deleting, never assumed) and is refused while the run is live.
"""

from __future__ import annotations

import sqlite3
import unicodedata

from server.runstatus import LIVE_STATUSES
from sim import validate
from sim.errors import ParameterError

MAX_NAME_CHARS = 200
MAX_NOTES_CHARS = 10000
NOTES_CONTROLS_ALLOWED = frozenset("\n\r\t")
"""Control characters notes may hold: line breaks and tabs."""


class UnknownRunError(LookupError):
    """A write named a run id that is not in the store."""

    def __init__(self, run_id: int) -> None:
        super().__init__(f"no run with id {run_id}")
        self.run_id = run_id


class RunIsLiveError(RuntimeError):
    """The run is queued or running: it holds the rig and is still being recorded."""

    def __init__(self, run_id: int, status: str) -> None:
        super().__init__(f"run {run_id} is {status}: a run that holds the rig cannot be "
                         f"deleted; stop it first (POST /api/runs/{run_id}/stop)")
        self.run_id = run_id
        self.status = status


def checked_name(name: object) -> str:
    """The new name of a run (ParameterError "name: …" otherwise)."""
    return validate.text("name", name, MAX_NAME_CHARS)


def checked_notes(notes: object) -> str:
    """The run's new notes (ParameterError "notes: …" otherwise)."""
    if not isinstance(notes, str) or len(notes) > MAX_NOTES_CHARS:
        raise ParameterError("notes", f"must be a text of 0 to {MAX_NOTES_CHARS} characters, "
                             f"got {validate.shown(notes)}")
    for i, c in enumerate(notes):
        kind = unicodedata.category(c)
        if kind == "Cs" or (kind == "Cc" and c not in NOTES_CONTROLS_ALLOWED):
            raise ParameterError("notes", "must not hold control characters other than line "
                                 f"breaks and tabs, nor lone surrogates; character {i + 1} "
                                 f"is U+{ord(c):04X}")
    return notes


def status_of(db: sqlite3.Connection, run_id: int) -> str:
    """The stored status of the run (UnknownRunError if there is none)."""
    found = db.execute("SELECT status FROM runs WHERE id = ?", (run_id,)).fetchone()
    if found is None:
        raise UnknownRunError(run_id)
    status: str = found[0]
    return status


def annotate(db: sqlite3.Connection, run_id: int, name: str | None,
             notes: str | None) -> None:
    """Set the run's name and/or notes (None: left as it is); any run, a live one too."""
    status_of(db, run_id)
    if name is not None:
        db.execute("UPDATE runs SET name = ? WHERE id = ?", (checked_name(name), run_id))
    if notes is not None:
        db.execute("UPDATE runs SET notes = ? WHERE id = ?", (checked_notes(notes), run_id))


def delete_run(db: sqlite3.Connection, run_id: int) -> tuple[int, int]:
    """Delete an ended run with its events and samples; (events, sample chunks) deleted.

    RunIsLiveError while it is queued or running, UnknownRunError for an unknown id."""
    if int(db.execute("PRAGMA foreign_keys").fetchone()[0]) != 1:
        raise RuntimeError("foreign keys are off on the store's connection: deleting a run "
                           "would leave its events and samples behind")
    status = status_of(db, run_id)
    if status in LIVE_STATUSES:
        raise RunIsLiveError(run_id, status)
    events = int(db.execute("SELECT COUNT(*) FROM events WHERE run_id = ?",
                            (run_id,)).fetchone()[0])
    chunks = int(db.execute("SELECT COUNT(*) FROM samples WHERE run_id = ?",
                            (run_id,)).fetchone()[0])
    db.execute("DELETE FROM runs WHERE id = ?", (run_id,))
    return events, chunks
