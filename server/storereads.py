"""Reads of the run store (server.store), each on a connection inside one read transaction
(one snapshot): a run with its events, the list of runs (a page of them, filtered, and how
many match), the samples, and the trace as CSV pieces (server.tracecsv) read a few stored
chunks at a time.

The list's filters (RunFilter) are ANDed: `name` a case-insensitive substring of the name
(Unicode case folding, the SQL function casefold that Store registers on its connections),
`status` and `controller` exact, `since` ≤ created_at < `until` (ISO 8601 UTC text in the
store's format, server.storevalues.iso_utc). Status, controller and created_at are indexed
(server.storeschema); a name is matched by scanning, which a few thousand runs do in
milliseconds."""

from __future__ import annotations

import contextlib
import json
import sqlite3
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from server import tracecsv
from server.storeschema import STATUSES
from server.storevalues import blocks, iso_utc
from sim.controller import CONTROLLER_KINDS
from sim.errors import ParameterError

RUN_FIELDS = (
    "id, name, status, error, created_at, started_at, ended_at, n_samples, duration_s, "
    "scenario, parameters, metrics, columns, rate_hz, pace, notes, controller, gains"
)
LIST_FIELDS = "id, name, status, created_at, duration_s, metrics, notes, controller, gains"
JSON_FIELDS = ("scenario", "parameters", "metrics", "columns", "gains")


@dataclass(frozen=True)
class RunFilter:
    """Which runs a list shows (module docstring); None: any."""

    name: str | None = None
    status: str | None = None
    controller: str | None = None
    since: str | None = None
    until: str | None = None

    def where(self) -> tuple[str, tuple[Any, ...]]:
        """The SQL condition ("" for none) and its parameters."""
        terms: list[str] = []
        values: list[Any] = []
        if self.name:
            terms.append("instr(casefold(name), ?) > 0")
            values.append(self.name.casefold())
        for column in ("status", "controller"):
            value = getattr(self, column)
            if value is not None:
                terms.append(f"{column} = ?")
                values.append(value)
        if self.since is not None:
            terms.append("created_at >= ?")
            values.append(self.since)
        if self.until is not None:
            terms.append("created_at < ?")
            values.append(self.until)
        return (" WHERE " + " AND ".join(terms) if terms else ""), tuple(values)

Reader = Callable[[], contextlib.AbstractContextManager[sqlite3.Connection]]
"""Opens one read transaction (Store._read)."""


def get_run(db: sqlite3.Connection, run_id: int) -> dict[str, Any] | None:
    """The run with its events in order, or None (Store.get_run)."""
    row = db.execute(f"SELECT {RUN_FIELDS} FROM runs WHERE id = ?", (run_id,)).fetchone()
    if row is None:
        return None
    events = db.execute(
        'SELECT "index", t, kind, data FROM events WHERE run_id = ? ORDER BY seq',
        (run_id,),
    ).fetchall()
    run = _record(RUN_FIELDS, row)
    run["events"] = [
        {"index": index, "t": t, "kind": kind, **json.loads(data)}
        for index, t, kind, data in events
    ]
    return run


def _record(fields: str, row: tuple[Any, ...]) -> dict[str, Any]:
    """A stored row as a mapping of its fields, the JSON ones decoded."""
    names = [name.strip() for name in fields.split(",")]
    run = dict(zip(names, row, strict=True))
    for field in JSON_FIELDS:
        if run.get(field) is not None:
            run[field] = json.loads(run[field])
    return run


def list_runs(db: sqlite3.Connection, limit: int, offset: int = 0,
              where: RunFilter = RunFilter()) -> list[dict[str, Any]]:
    """Up to `limit` runs matching `where`, newest first, the first `offset` of them
    skipped (Store.list_runs)."""
    condition, values = where.where()
    rows = db.execute(
        f"SELECT {LIST_FIELDS} FROM runs{condition} ORDER BY id DESC LIMIT ? OFFSET ?",
        (*values, int(limit), int(offset)),
    ).fetchall()
    return [_record(LIST_FIELDS, row) for row in rows]


def count_runs(db: sqlite3.Connection, where: RunFilter = RunFilter()) -> int:
    """How many runs match `where` (Store.count_runs)."""
    condition, values = where.where()
    return int(db.execute(f"SELECT COUNT(*) FROM runs{condition}", values).fetchone()[0])


def sample_count(db: sqlite3.Connection, run_id: int) -> int:
    found = db.execute("SELECT n_samples FROM runs WHERE id = ?", (run_id,)).fetchone()
    return 0 if found is None else int(found[0])


def stored_shape(db: sqlite3.Connection, run_id: int) -> tuple[int, list[str]] | None:
    """(rows stored, column names) of the run, or None for an unknown run."""
    found = db.execute("SELECT n_samples, columns FROM runs WHERE id = ?",
                       (run_id,)).fetchone()
    return None if found is None else (int(found[0]), list(json.loads(found[1])))


def read_samples(db: sqlite3.Connection, run_id: int, start: int,
                 stop: int | None) -> np.ndarray:
    """Rows start … stop − 1, stop clipped to what is stored (Store.read_samples)."""
    shape = stored_shape(db, run_id)
    if shape is None:
        return np.empty((0, 0))
    stored, width = shape[0], len(shape[1])
    stop = stored if stop is None else min(stop, stored)
    if start >= stop:
        return np.empty((0, width))
    first = db.execute(
        "SELECT MAX(first_index) FROM samples WHERE run_id = ? AND first_index <= ?",
        (run_id, start),
    ).fetchone()[0]
    parts = [
        block[max(start - at, 0) : stop - at]
        for at, block in blocks(db, run_id, first or 0, stop, width)
    ]
    out = np.concatenate(parts, dtype=np.float64) if parts else np.empty((0, width))
    if len(out) != stop - start:
        raise RuntimeError(f"run {run_id}: rows {start}…{stop - 1} are not all stored")
    return out


def csv_pieces(read: Reader, run_id: int, stored: int, columns: list[str],
               chunk_rows: int) -> Iterator[str]:
    """The header, then the first `stored` rows about `chunk_rows` a piece, each piece read
    in its own short transaction (committed samples never change, so the prefix stays
    consistent while the writer appends)."""
    yield tracecsv.header_line(columns)
    at = 0  # always the first index of a stored chunk: chunks are read whole
    while at < stored:
        with read() as db:
            found = list(blocks(db, run_id, at, min(at + chunk_rows, stored), len(columns)))
        if not found or found[0][0] != at:
            raise RuntimeError(f"run {run_id}: the samples from index {at} are missing")
        at = found[-1][0] + len(found[-1][1])
        yield tracecsv.format_rows(np.concatenate([b for _, b in found]))


def casefold(text: str | None) -> str | None:
    """SQL casefold(text): Unicode case folding, for the name filter."""
    return text.casefold() if isinstance(text, str) else text


def run_filter(name: str | None, status: str | None, controller: str | None,
            since: str | None, until: str | None) -> RunFilter:
    """The list's filters, checked (ParameterError naming the field)."""
    if name is not None and not isinstance(name, str):
        raise ParameterError("name", f"must be text, got {type(name).__name__}")
    if status is not None and status not in STATUSES:
        raise ParameterError("status", f"must be one of {', '.join(STATUSES)}, got {status!r}")
    if controller is not None and controller not in CONTROLLER_KINDS:
        raise ParameterError("controller", f"must be one of {', '.join(CONTROLLER_KINDS)}, "
                             f"got {controller!r}")
    times: dict[str, str | None] = {"since": since, "until": until}
    for field, value in times.items():
        if value is not None:
            try:
                times[field] = iso_utc(value)
            except ValueError:
                raise ParameterError(field, "must be an ISO 8601 date or date-time, e.g. "
                                     "2026-12-17 or 2026-12-17T09:30:00Z (UTC without a "
                                     f"zone), got {value!r:.60}") from None
    return RunFilter(name or None, status, controller, times["since"], times["until"])
