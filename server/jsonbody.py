"""JSON request bodies that Python floats and UTF-8 can hold, checked as they are parsed.

Python's json reads any integer literal (``1`` then 400 zeros) and any ``\\uXXXX`` escape,
a lone surrogate (``"\\ud800"``) included; neither fits the model (a float, a text stored as
UTF-8), and both made 500s deep inside. Here a body is parsed once with

- integer and fraction literals beyond the float range (|x| > 1.8e308), and the non-JSON
  literals ``NaN``, ``Infinity``, ``-Infinity``, kept aside as `_Bad` markers, and
- then one walk over the parsed value for the markers and for lone surrogates in any text,
  keys included,

so the first problem is a 422 in FastAPI's error shape naming the field by its path
(``["body", "scenario", "road", "height_m"]``), as docs/api.md says. Use it as a router's
``route_class`` (server/api.py): every route of that router reads its body through it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Coroutine
from typing import Any

from fastapi import HTTPException, Request, Response
from fastapi.routing import APIRoute

from sim.validate import SHOWN_CHARS

FLOAT_MAX = 1.7976931348623157e308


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
    # 309 digits reach the float range's end (FLOAT_MAX ≈ 1.8e308); float() of a longer
    # text is inf, and int() of one over 4300 digits would raise
    if len(text.lstrip("-")) >= 309 and not math.isfinite(float(text)):
        return _Bad(f"the integer {_literal_text(text)} is beyond the float range "
                    f"(magnitude at most {FLOAT_MAX:.4g})")
    return int(text)


def _float(text: str) -> float | _Bad:
    x = float(text)
    if not math.isfinite(x):
        return _Bad(f"the number {_literal_text(text)} is beyond the float range "
                    f"(magnitude at most {FLOAT_MAX:.4g})")
    return x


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


def find_problem(value: object) -> tuple[list[str | int], str] | None:
    """The first value of a parsed body (in document order) the model cannot hold, as
    (path, why), else None; a key is checked before the value under it.

    Iterative (a stack, not recursion), so a deeply nested body cannot exhaust the stack.
    """
    stack: list[tuple[list[str | int], object]] = [([], value)]
    while stack:
        path, item = stack.pop()
        if isinstance(item, _Bad):
            return path, item.why
        if isinstance(item, str):
            if _has_surrogate(item):
                return path, _surrogate_why(item, "text")
        elif isinstance(item, dict):
            for key, child in reversed(item.items()):
                if _has_surrogate(key):
                    return [*path, _key(key)], _surrogate_why(key, "key")
                stack.append(([*path, _key(key)], child))
        elif isinstance(item, list):
            stack.extend(([*path, i], child) for i, child in reversed(list(enumerate(item))))
    return None


def _dotted(path: list[str | int]) -> str:
    """["lqr", "K", 0] -> "lqr.K[0]", as sim names fields."""
    text = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in path)
    return text.removeprefix(".")


def loads(body: bytes) -> Any:
    """Parse a body as json.loads does, then raise a 422 HTTPException (FastAPI's shape,
    loc "body" and the path) for the first problem `find_problem` finds."""
    value = json.loads(body, parse_int=_int, parse_float=_float, parse_constant=_constant)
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
            self._json = loads(await self.body())
        return self._json


class CheckedJsonRoute(APIRoute):
    """An APIRoute that hands its handler a `CheckedJsonRequest`."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def checked(request: Request) -> Response:
            return await handler(CheckedJsonRequest(request.scope, request.receive))

        return checked
