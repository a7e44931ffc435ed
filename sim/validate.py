"""Checks shared by every object built from user input (parameters, roads, scenarios).

A check names the dotted field and the accepted range, e.g.
"road.speed_mps must be > 0 and <= 100, got 0.0". A message quotes at most `SHOWN_CHARS`
characters of what it was given (`shown`): a 7 MB value must not come back in the error.
"""

from __future__ import annotations

import math
import reprlib
import unicodedata
from collections.abc import Mapping
from typing import Any

from sim.errors import ParameterError

SHOWN_CHARS = 80
"""Longest quotation of a given value in an error message."""
_REPR = reprlib.Repr()
_REPR.maxstring = _REPR.maxother = SHOWN_CHARS
_REPR.maxlevel = 3


def shown(value: object) -> str:
    """``repr(value)`` cut to at most SHOWN_CHARS characters ("…" marks a cut), without
    formatting more of a huge list or text than it shows."""
    text = _REPR.repr(value)
    return text if len(text) <= SHOWN_CHARS else text[: SHOWN_CHARS - 1] + "…"


def _describe_range(lo: float | None, hi: float | None, lo_open: bool, hi_open: bool) -> str:
    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {lo:g}")
    if hi is not None:
        parts.append(f"{'<' if hi_open else '<='} {hi:g}")
    return " and ".join(parts) if parts else "finite"


def number(
    field: str,
    value: object,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> float:
    """Return ``value`` as a finite float inside [lo, hi] (or the open variants), else raise."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        accepted = _describe_range(lo, hi, lo_open, hi_open)
        raise ParameterError(field, f"must be a number ({accepted}), got {shown(value)}")
    x = float(value)
    if not math.isfinite(x):
        accepted = _describe_range(lo, hi, lo_open, hi_open)
        raise ParameterError(field, f"must be finite ({accepted}), got {x!r}")
    too_low = lo is not None and (x <= lo if lo_open else x < lo)
    too_high = hi is not None and (x >= hi if hi_open else x > hi)
    if too_low or too_high:
        raise ParameterError(field, f"must be {_describe_range(lo, hi, lo_open, hi_open)}, "
                             f"got {x:g}")
    return x


def integer(field: str, value: object, lo: int, hi: int) -> int:
    """Return ``value`` as an int in [lo, hi]; floats with an integral value are accepted."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ParameterError(field, f"must be an integer from {lo} to {hi}, got {shown(value)}")
    if isinstance(value, float) and (not math.isfinite(value) or value != int(value)):
        raise ParameterError(field, f"must be an integer from {lo} to {hi}, got {value!r}")
    n = int(value)
    if not lo <= n <= hi:
        raise ParameterError(field, f"must be an integer from {lo} to {hi}, got {n}")
    return n


def boolean(field: str, value: object) -> bool:
    if not isinstance(value, bool):
        raise ParameterError(field, f"must be true or false, got {shown(value)}")
    return value


def choice(field: str, value: object, allowed: tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in allowed:
        raise ParameterError(field, f"must be one of {', '.join(allowed)}, got {shown(value)}")
    return value


def mapping(field: str, value: object) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ParameterError(field, f"must be an object (a table of named values), got "
                             f"{shown(value)}")
    for key in value:
        if not isinstance(key, str):
            raise ParameterError(field, f"keys must be strings, got {shown(key)}")
    return value


def no_unknown_keys(field: str, value: Mapping[str, Any], known: set[str]) -> None:
    unknown = sorted(set(value) - known)
    if unknown:
        where = f"{field}." if field else ""
        name = unknown[0] if len(unknown[0]) <= SHOWN_CHARS else unknown[0][:SHOWN_CHARS] + "…"
        raise ParameterError(
            f"{where}{name}",
            f"is not a known field; known fields: {', '.join(sorted(known))}",
        )


def text(field: str, value: object, max_chars: int) -> str:
    """Return ``value`` as a text of 1 to ``max_chars`` characters, none of them a control
    character (C0 U+0000–U+001F, DEL U+007F, C1 U+0080–U+009F: CR, LF, NUL, TAB among them)
    or a lone surrogate (U+D800–U+DFFF, which no UTF-8 text can hold)."""
    if not isinstance(value, str) or not 0 < len(value) <= max_chars:
        raise ParameterError(field, f"must be a text of 1 to {max_chars} characters, got "
                             f"{shown(value)}")
    for i, c in enumerate(value):
        kind = unicodedata.category(c)
        if kind in ("Cc", "Cs"):
            what = "a control character" if kind == "Cc" else "a lone surrogate"
            raise ParameterError(field, f"must not hold control characters or lone "
                                 f"surrogates; character {i + 1} is U+{ord(c):04X} ({what})")
    return value


def join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name
