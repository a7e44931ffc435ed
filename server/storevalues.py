"""The values the run store writes and checks (server.store): strict JSON, ISO 8601 times,
the checks of a writer's arguments, and the sample blocks as they are stored (one BLOB of
little-endian float64 per chunk, row after row)."""

from __future__ import annotations

import json
import math
import numbers
import sqlite3
from collections.abc import Iterator, Mapping
from datetime import UTC, datetime
from typing import TypeGuard

import numpy as np


def now_iso() -> str:
    """The current time, ISO 8601 UTC to the millisecond: 2024-05-01T12:00:00.123Z."""
    return datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def is_integer(value: object) -> TypeGuard[int]:
    """An int or numpy integer, not a bool."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool | np.bool_)


def is_real(value: object) -> TypeGuard[float]:
    """A real number (int, float or numpy), not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)


def to_json(value: object) -> str:
    """Strict, compact JSON: numpy values as Python ones, non-finite floats as null."""
    return json.dumps(plain(value), allow_nan=False, ensure_ascii=False,
                      separators=(",", ":"))


def plain(value: object) -> object:
    """``value`` with numpy scalars and arrays as Python values, non-finite floats as None."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {key: plain(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [plain(item) for item in value]
    return value


def blocks(db: sqlite3.Connection, run_id: int, first: int, stop: int,
           width: int) -> Iterator[tuple[int, np.ndarray]]:
    """(first_index, rows) of the stored chunks that start in [first, stop), in order."""
    cursor = db.execute(
        "SELECT first_index, n_rows, data FROM samples "
        "WHERE run_id = ? AND first_index >= ? AND first_index < ? ORDER BY first_index",
        (run_id, first, stop),
    )
    for at, n, blob in cursor:
        yield at, np.frombuffer(blob, dtype="<f8").reshape(n, width)
