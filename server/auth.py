"""The operator token (SPEC 10): with a token set, every route but /api/health and /api/estop
needs it, as "Authorization: Bearer TOKEN" or the cookie the page sets after asking once."""

from __future__ import annotations

import hmac

from fastapi import HTTPException, Request, WebSocket

COOKIE = "quartercar_token"


def _presented(headers_auth: str | None, cookie: str | None) -> str | None:
    if headers_auth and headers_auth.lower().startswith("bearer "):
        return headers_auth[7:].strip()
    return cookie


def token_ok(expected: str | None, auth_header: str | None, cookie: str | None) -> bool:
    if expected is None:
        return True
    given = _presented(auth_header, cookie)
    return given is not None and hmac.compare_digest(given.encode(), expected.encode())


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
