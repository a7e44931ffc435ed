"""The operator token (docs/safety.md §Web origins, hosts and tokens): with a token set,
every route but /api/health and /api/estop needs it, as "Authorization: Bearer TOKEN" or the
cookie the page sets after asking once.

A token may hold any printable characters, ASCII or not (``+ / = % ; "`` and spaces
included). Both ways carry its UTF-8 bytes:

- the header as sent (a client sends UTF-8; the server reads header bytes as Latin-1, so
  the bytes are recovered from that text unchanged);
- the cookie percent-encoded (the page's ``encodeURIComponent``: a cookie value cannot hold
  ``;``, ``,``, spaces or quotes as they are), decoded here; a value without ``%`` is taken
  as it is.

The comparison of the bytes is in constant time (hmac.compare_digest).
"""

from __future__ import annotations

import hmac
from urllib.parse import unquote_to_bytes

from fastapi import HTTPException, Request, WebSocket

COOKIE = "quartercar_token"


def token_problem(token: str) -> str | None:
    """Why ``token`` cannot be an operator token (None if it can): a control character
    cannot be sent in a header, and spaces at its ends are lost to trimming on the way."""
    if any(not c.isprintable() and c != " " for c in token):
        return ("the token must be printable characters (no control characters, line breaks "
                "or blanks other than the space)")
    if token != token.strip():
        return "the token must not begin or end with a space"
    return None


def _header_bytes(auth_header: str | None) -> bytes | None:
    if auth_header is None or not auth_header.lower().startswith("bearer "):
        return None
    try:
        # only ASCII blanks: a UTF-8 byte read as Latin-1 may be U+0085 or U+00A0
        return auth_header[7:].strip(" \t").encode("latin-1")
    except UnicodeEncodeError:
        return None


def _cookie_bytes(cookie: str | None) -> bytes | None:
    if cookie is None:
        return None
    try:
        return unquote_to_bytes(cookie.encode("latin-1"))
    except UnicodeEncodeError:  # Python's cookie unquoting can make characters above U+00FF
        return None


def token_ok(expected: str | None, auth_header: str | None, cookie: str | None) -> bool:
    """True without a token, else when the Bearer header (if present, the one checked) or
    else the percent-decoded cookie is the token."""
    if expected is None:
        return True
    has_header = auth_header is not None and auth_header.lower().startswith("bearer ")
    given = _header_bytes(auth_header) if has_header else _cookie_bytes(cookie)
    return given is not None and hmac.compare_digest(given, expected.encode("utf-8"))


def require_token(request: Request) -> None:
    expected = request.app.state.settings.token
    if not token_ok(expected, request.headers.get("authorization"),
                    request.cookies.get(COOKIE)):
        raise HTTPException(401, "operator token required (Authorization: Bearer TOKEN)",
                            headers={"WWW-Authenticate": "Bearer"})


def websocket_token_ok(websocket: WebSocket) -> bool:
    expected = websocket.app.state.settings.token
    return token_ok(expected, websocket.headers.get("authorization"),
                    websocket.cookies.get(COOKIE))
