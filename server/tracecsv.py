"""The one CSV format of a trace (docs/physics.md §17): `quartercar simulate --out` and the
server's GET /api/runs/{id}/csv both write it through this module, so the two are
byte-identical for the same run.

    t,zr,zs,…,acc_u_meas        header: sim.simulator.COLUMNS, comma-separated
    0.0,0.0,-1.2e-05,…          one line per control tick, "\\n" line ends

Each value is the shortest text that reads back as the same float64 (Python's ``repr``):
exact, with NaN as ``nan`` and infinities as ``inf``/``-inf`` (numpy.loadtxt and
float() read them). The t column is the simulator's t_k = k / f (sim.controlloop
ControlLoop.time_of): "0.009", not 9·0.001's "0.009000000000000001"; the store keeps the
rows as float64, so the server writes the very same text. What the CSV does not say (units,
meanings, scenario, events) is in its JSON sidecar, server/runroutes.py.
Rows are formatted ``chunk_rows`` at a time, so a long run's CSV never
sits in memory as text.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import IO
from urllib.parse import quote

import numpy as np

from sim.simulator import COLUMNS

CHUNK_ROWS = 8192
"""Rows formatted into one piece of text by write_trace_csv."""

_NOT_IN_A_NAME = frozenset(',"\r\n')
_ATTR_CHARS = "!#$&+-.^_`|~"
"""RFC 5987 attr-char besides letters and digits: left as they are in filename*."""


def attachment(filename: str) -> str:
    """The Content-Disposition of a download named ``filename`` (RFC 6266): an ASCII
    ``filename="…"`` fallback (every character but printable ASCII, and ``" \\ %``, as
    ``_``) and ``filename*=UTF-8''…``, the name percent-encoded, which browsers prefer.

        attachment("run-3-テ.csv")
        -> "attachment; filename=\"run-3-_.csv\"; filename*=UTF-8''run-3-%E3%83%86.csv"

    Any text gives a valid header (control characters too: they are encoded, never sent).
    """
    fallback = "".join(c if " " <= c <= "~" and c not in '"\\%' else "_" for c in filename)
    encoded = quote(filename.encode("utf-8", "replace"), safe=_ATTR_CHARS)
    return f"attachment; filename=\"{fallback}\"; filename*=UTF-8''{encoded}"


def header_line(columns: Sequence[str] = COLUMNS) -> str:
    """The header line, newline included; ``columns`` default to the simulator's COLUMNS.

    A stored run passes its own recorded columns. Names are written as they are, so a name
    holding a comma, a quote or a line break is refused (ValueError).
    """
    for name in columns:
        if not name or _NOT_IN_A_NAME.intersection(name):
            raise ValueError(f"column name {name!r} cannot be a plain CSV header field")
    return ",".join(columns) + "\n"


def format_rows(rows: np.ndarray) -> str:
    """The lines of ``rows`` (shape (n, m), float64), each ending in a newline; "" for n = 0."""
    if rows.ndim != 2:
        raise ValueError(f"rows must be two-dimensional (n, columns), got shape {rows.shape}")
    return "".join(",".join(map(repr, row)) + "\n" for row in rows.tolist())


def write_trace_csv(out: IO[str], data: np.ndarray, *, chunk_rows: int = CHUNK_ROWS) -> None:
    """Header COLUMNS, then one row per tick of ``data`` (shape (n, len(COLUMNS)))."""
    if data.ndim != 2 or data.shape[1] != len(COLUMNS):
        raise ValueError(
            f"a trace has shape (n, {len(COLUMNS)}) for its {len(COLUMNS)} columns, "
            f"got {data.shape}"
        )
    if chunk_rows < 1:
        raise ValueError(f"chunk_rows must be >= 1, got {chunk_rows}")
    out.write(header_line())
    for start in range(0, len(data), chunk_rows):
        out.write(format_rows(data[start : start + chunk_rows]))
