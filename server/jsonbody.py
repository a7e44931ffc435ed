"""JSON request bodies that Python floats and UTF-8 can hold, checked as they are parsed.

Python's json reads any integer literal (``1`` then 400 zeros) and any ``\\uXXXX`` escape,
a lone surrogate (``"\\ud800"``) included; neither fits the model (a float, a text stored as
UTF-8), and both made 500s deep inside. Here a body is parsed by json.loads with the
non-JSON literals ``NaN``, ``Infinity``, ``-Infinity`` kept aside as `_Bad` markers, then

- searched at C speed for what could be a problem (`_suspect`: a run of 100 digits, a
  three-digit exponent, ``NaN``/``Infinity``, a raw surrogate, a surrogate escape that is
  not half of a pair). A value below 1e308 needs neither of the first two, so nearly every
  body ends there, at a fraction of json.loads's own time;
- else walked, to name the first problem: an integer or a float beyond the float range, a
  marker, a lone surrogate in any text or key (a false alarm, e.g. ``NaN`` inside a name,
  walks and finds nothing).

The problem is a 422 in FastAPI's error shape naming the field by its path
(``["body", "scenario", "road", "height_m"]``), as docs/api.md says. A body over 64 KiB is
parsed in the thread pool, never on the event loop. Use `CheckedJsonRoute` as a router's
``route_class`` (server/api.py): every route of that router reads its body through it.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Coroutine, Iterator
from typing import Any

from fastapi import HTTPException, Request, Response
from fastapi.routing import APIRoute
from starlette.concurrency import run_in_threadpool

from sim.validate import SHOWN_CHARS

FLOAT_MAX = 1.7976931348623157e308
INLINE_BYTES = 64 * 1024
"""Bodies up to this size are parsed on the event loop; larger ones in the thread pool."""
_MARKS = bytes.maketrans(b"0123456789E", b"0000000000e")
"""Every digit as 0, E as e: a long number becomes a run of 0s, an exponent e000."""
_SURROGATE_ESCAPE = re.compile(rb"\\u[dD][89a-fA-F]")
_RAW_SURROGATE = re.compile(rb"\xed[\xa0-\xbf]")  # U+D800-U+DFFF as (CESU-8) bytes


def _suspect(body: bytes, value: Any) -> bool:
    """False if `find_problem` would find nothing in ``value``, parsed from ``body``, told
    from the body's text and C-speed checks; True may be a false alarm (a long number or
    NaN inside a text), which only costs the walk."""
    marks = body.translate(_MARKS, b"+")
    if (b"0" * 100 in marks  # a number of 100 digits may pass 1.8e308; fewer cannot ...
            or b"e000" in marks  # ... unless its exponent has three digits
            or b"NaN" in body or b"Infinity" in body or _RAW_SURROGATE.search(body)):
        return True
    if _SURROGATE_ESCAPE.search(body):  # halves of pairs, or lone ones: UTF-8 tells
        try:
            json.dumps(value, ensure_ascii=False).encode("utf-8")
        except ValueError:  # UnicodeEncodeError
            return True
    return False
_RANGE = f"beyond the float range (magnitude at most {FLOAT_MAX:.4g})"


class _Bad:
    """A literal that parsed but that the model cannot hold; ``why`` says what it is."""

    __slots__ = ("why",)

    def __init__(self, why: str) -> None:
        self.why = why


def _literal_text(text: str) -> str:
    if len(text) <= 24:
        return text
    return f"{text[:12]}…({len(text)} characters)"


def _int(text: str) -> int | _Bad:
    """Only for a body json.loads refused for an integer over Python's 4300-digit limit."""
    # 309 digits reach the float range's end (FLOAT_MAX ≈ 1.8e308); float() of a longer
    # text is inf, and int() of one over 4300 digits would raise
    if len(text.lstrip("-")) >= 309 and not math.isfinite(float(text)):
        return _Bad(f"the integer {_literal_text(text)} is {_RANGE}")
    return int(text)


def _constant(text: str) -> _Bad:
    return _Bad(f"{text} is not a JSON number; give a finite number")


def _has_surrogate(text: str) -> bool:
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return True
    return False


def _surrogate_why(text: str, what: str) -> str:
    at = next(i for i, c in enumerate(text) if 0xD800 <= ord(c) <= 0xDFFF)
    return (f"character {at + 1} of the {what} is a lone surrogate U+{ord(text[at]):04X}, "
            "which UTF-8 cannot hold")


def _key(key: str) -> str:
    if _has_surrogate(key):
        key = key.encode("utf-8", "backslashreplace").decode("ascii")
    return key if len(key) <= SHOWN_CHARS else key[:SHOWN_CHARS] + "…"


def _scalar_problem(item: object) -> str | None:
    if isinstance(item, _Bad):
        return item.why
    if isinstance(item, str) and _has_surrogate(item):
        return _surrogate_why(item, "text")
    if isinstance(item, float) and not math.isfinite(item):
        return f"the number is {_RANGE}"  # NaN and Infinity are markers: this overflowed
    if isinstance(item, int) and not isinstance(item, bool) and abs(item) > FLOAT_MAX:
        return f"the integer {_literal_text(str(item))} is {_RANGE}"
    return None


def _children(item: dict[str, Any] | list[Any]) -> Iterator[tuple[Any, Any]]:
    return iter(item.items()) if isinstance(item, dict) else iter(enumerate(item))


def _part(key: str | int) -> str | int:
    return _key(key) if isinstance(key, str) else key


def find_problem(value: object) -> tuple[list[str | int], str] | None:
    """The first value of a parsed body (in document order) the model cannot hold, as
    (path, why), else None; a key is checked before the value under it.

    Iterative, one iterator per open container (not recursion, not one entry per value):
    a deeply nested body cannot exhaust the stack, a long list costs no memory. The common
    values (a finite float, an int in range, an ASCII text) take one type test each.
    """
    if not isinstance(value, dict | list):
        why = _scalar_problem(value)
        return None if why is None else ([], why)
    stack: list[tuple[list[str | int], Iterator[tuple[Any, Any]], bool]] = [
        ([], _children(value), isinstance(value, dict))]
    while stack:
        path, children, keyed = stack[-1]
        for key, child in children:
            if keyed and _has_surrogate(key):
                return [*path, _key(key)], _surrogate_why(key, "key")
            kind = type(child)
            if kind is float:
                if child - child == 0.0:  # finite (inf - inf is NaN)
                    continue
            elif kind is int:
                if -FLOAT_MAX <= child <= FLOAT_MAX:  # exact: Python compares int and float
                    continue
            elif kind is str:
                if child.isascii():
                    continue
            elif kind is dict or kind is list:
                stack.append(([*path, _part(key)], _children(child), kind is dict))
                break
            why = _scalar_problem(child)
            if why is not None:
                return [*path, _part(key)], why
        else:
            stack.pop()
    return None


def _dotted(path: list[str | int]) -> str:
    """["lqr", "K", 0] -> "lqr.K[0]", as sim names fields."""
    text = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in path)
    return text.removeprefix(".")


def _parse(body: bytes) -> Any:
    try:
        return json.loads(body, parse_constant=_constant)
    except json.JSONDecodeError:
        raise
    except ValueError:  # an integer literal over Python's 4300 digits: read it as text
        return json.loads(body, parse_int=_int, parse_constant=_constant)


def loads(body: bytes) -> Any:
    """Parse a body as json.loads does, then raise a 422 HTTPException (FastAPI's shape,
    loc "body" and the path) for the first problem `find_problem` finds."""
    value = _parse(body)
    if not _suspect(body, value):
        return value
    problem = find_problem(value)
    if problem is not None:
        path, why = problem
        field = _dotted(path)
        raise HTTPException(422, [{"loc": ["body", *path],
                                   "msg": f"{field}: {why}" if field else why,
                                   "type": "value_error"}])
    return value


class CheckedJsonRequest(Request):
    """A Request whose ``json()`` is `loads` (cached as Starlette caches its own)."""

    async def json(self) -> Any:
        if not hasattr(self, "_json"):
            body = await self.body()
            if len(body) <= INLINE_BYTES:
                self._json = loads(body)
            else:  # a large body's parse must not hold up the event loop (the stream)
                self._json = await run_in_threadpool(loads, body)
        return self._json


class CheckedJsonRoute(APIRoute):
    """An APIRoute that hands its handler a `CheckedJsonRequest`."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def checked(request: Request) -> Response:
            return await handler(CheckedJsonRequest(request.scope, request.receive))

        return checked
