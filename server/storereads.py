"""Reads of the run store (server.store), each on a connection inside one read transaction
(one snapshot): a run with its events, the list of runs, the samples, and the trace as CSV
pieces (server.tracecsv) read a few stored chunks at a time."""

from __future__ import annotations

import contextlib
import json
import sqlite3
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from server import tracecsv
from server.storevalues import blocks

RUN_FIELDS = (
    "id, name, status, error, created_at, started_at, ended_at, n_samples, duration_s, "
    "scenario, parameters, metrics, columns, rate_hz, pace"
)
LIST_FIELDS = "id, name, status, created_at, duration_s, metrics"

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
    names = [name.strip() for name in RUN_FIELDS.split(",")]
    run = dict(zip(names, row, strict=True))
    for field in ("scenario", "parameters", "metrics", "columns"):
        if run[field] is not None:
            run[field] = json.loads(run[field])
    run["events"] = [
        {"index": index, "t": t, "kind": kind, **json.loads(data)}
        for index, t, kind, data in events
    ]
    return run


def list_runs(db: sqlite3.Connection, limit: int) -> list[dict[str, Any]]:
    """Up to `limit` runs, newest first (Store.list_runs)."""
    rows = db.execute(
        f"SELECT {LIST_FIELDS} FROM runs ORDER BY id DESC LIMIT ?", (int(limit),)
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
