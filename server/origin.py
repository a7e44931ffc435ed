"""Web origin rules: which Host a request may name, which page may change state, and in what.

A browser runs any page's script against any address, loopback included. Three rules keep a
foreign page (another site, or a DNS-rebinding name that points at 127.0.0.1) from starting,
stopping or tuning a test, or reading the stream (docs/safety.md §Web origins):

1. **Host allow-list**, every request (HTTP and WebSocket, the dashboard's files included):
   the Host header's name must be one of ``LOOPBACK_HOSTS`` (any port), the bound address
   when it is not a wildcard, or a configured name (``allowed_hosts``). Else 421 (400 when
   the header is missing, malformed or repeated).
2. **Origin**, on every state-changing request (any method but GET, HEAD, OPTIONS) and on the
   WebSocket handshake: an ``Origin`` header, when present, must be the server's own origin
   (the request's scheme and the port its Host header names, with any allowed host name:
   a page of localhost:8000 may drive 127.0.0.1:8000) or a configured
   one (``allowed_origins``); ``null`` is refused. A missing Origin passes (curl, scripts,
   the CLI: browsers always send one on these requests). ``Sec-Fetch-Site: cross-site`` is
   refused too. Else 403.
3. **JSON only**: a state-changing request with a body must say ``Content-Type:
   application/json`` (a form post, text/plain: 415). The e-stop is exempt: it ignores any
   body, and a local client's press must never fail on its shape; a foreign page's press
   is still refused by rule 2.

`check` is the whole decision, pure (method, path, headers, policy in; a `Refusal` or None
out); `OriginGuard` is the pure-ASGI middleware around it, outermost in the app
(server/app.py), so it runs before anything else and never reads a body.
"""

from __future__ import annotations

import contextlib
import ipaddress
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from starlette.types import ASGIApp, Receive, Scope, Send

from sim.validate import SHOWN_CHARS

if TYPE_CHECKING:
    from starlette.applications import Starlette

    from server.settings import Settings

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]")
"""Host names allowed with any port, whatever is configured."""
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
"""Methods that change nothing; every other method is checked as state-changing."""
ESTOP_PATH = "/api/estop"
DEFAULT_PORTS = {"http": 80, "https": 443}
WILDCARDS = frozenset({"0.0.0.0", "[::]"})
_CHECKED_ONCE = ("host", "origin", "content-type", "sec-fetch-site")


@dataclass(frozen=True)
class Refusal:
    """Why a request is refused: the HTTP status and a sentence for ``detail``."""

    status: int
    detail: str


@dataclass(frozen=True)
class Policy:
    """The allowed Host names (normalised, without port) and extra origins
    ((scheme, host, port) triples)."""

    hosts: frozenset[str]
    origins: frozenset[tuple[str, str, int]]

    @classmethod
    def build(cls, bound_host: str = "127.0.0.1", allowed_hosts: Iterable[str] = (),
              allowed_origins: Iterable[str] = ()) -> Policy:
        """The loopback names, the bound address (unless a wildcard) and the configured names;
        ValueError names a configured entry that is not a host name or an origin."""
        hosts = set(LOOPBACK_HOSTS)
        with contextlib.suppress(ValueError):  # an address no Host header can name adds none
            bound = normalise_host(bound_host)
            if bound not in WILDCARDS:
                hosts.add(bound)
        hosts.update(normalise_host(h) for h in allowed_hosts)
        return cls(frozenset(hosts), frozenset(parse_origin(o) for o in allowed_origins))


def _shown(text: str) -> str:
    return repr(text if len(text) <= SHOWN_CHARS else text[:SHOWN_CHARS] + "…")


def split_host(value: str) -> tuple[str, int | None]:
    """A Host header (or an origin's authority) as (normalised host, port or None).

    "LocalHost:8000" -> ("localhost", 8000); "[0::1]" -> ("[::1]", None). ValueError for
    anything else (an empty name, a bad port, user info, a path).
    """
    if value.startswith("["):
        inner, sep, rest = value[1:].partition("]")
        if not sep:
            raise ValueError("an IPv6 address is missing its ']'")
        try:
            host = f"[{ipaddress.IPv6Address(inner).compressed}]"
        except ValueError:
            raise ValueError(f"{_shown(inner)} is not an IPv6 address") from None
        if rest and not rest.startswith(":"):
            raise ValueError("text after the IPv6 address")
        port_text = rest[1:] if rest else None
    else:
        name, sep, port = value.rpartition(":")
        host, port_text = (name, port) if sep else (value, None)
        host = host.lower()
        if not host or any(c in host for c in "/@[]?#\\: ") or not host.isprintable():
            raise ValueError(f"{_shown(host)} is not a host name")
    if port_text is None:
        return host, None
    if not port_text.isascii() or not port_text.isdigit() or not 0 < int(port_text) <= 65535:
        raise ValueError(f"port {_shown(port_text)} is not 1 to 65535")
    return host, int(port_text)


def normalise_host(value: str) -> str:
    """A configured host name or address, as compared with Host headers: lowercase, an IPv6
    address in brackets ("::1" and "[::1]" both give "[::1]"). No port: any port is allowed."""
    text = value.strip()
    with contextlib.suppress(ValueError):  # a bare IPv6 address gets its brackets
        text = f"[{ipaddress.IPv6Address(text).compressed}]"
    host, port = split_host(text)
    if port is not None:
        raise ValueError(f"give the host name {host!r} without a port (any port is allowed)")
    return host


def parse_origin(value: str) -> tuple[str, str, int]:
    """"http://Host:8000" -> ("http", "host", 8000), the port defaulting to the scheme's;
    ValueError for "null" or anything but scheme://host[:port] with scheme http or https."""
    scheme, sep, authority = value.partition("://")
    scheme = scheme.lower()
    if not sep or scheme not in DEFAULT_PORTS:
        raise ValueError(f"{_shown(value)} is not an origin (http://HOST[:PORT] or "
                         "https://HOST[:PORT])")
    host, port = split_host(authority)
    return scheme, host, DEFAULT_PORTS[scheme] if port is None else port


def check(method: str, path: str, headers: Sequence[tuple[str, str]], policy: Policy, *,
          scheme: str = "http", websocket: bool = False) -> Refusal | None:
    """None if the request may go on, else why not (the three rules of this module).

    ``headers``: (lowercase name, value) pairs as received; ``scheme`` the request's
    ("http", "https", "ws", "wss"); ``websocket`` for a handshake (``method`` is ignored).
    """
    seen: dict[str, list[str]] = {}
    for name, value in headers:
        if name in _CHECKED_ONCE:
            seen.setdefault(name, []).append(value)
    for name, values in seen.items():
        if len(values) > 1:
            return Refusal(400, f"the request has {len(values)} {name} headers; send one")
    host_header = seen.get("host", [None])[0]
    if host_header is None:
        return Refusal(400, "the request has no Host header")
    try:
        host, port = split_host(host_header)
    except ValueError as exc:
        return Refusal(400, f"the Host header {_shown(host_header)} is malformed: {exc}")
    if host not in policy.hosts:
        # the names it does answer for are not listed: a rebound page can read this answer
        return Refusal(421, f"this server does not answer for the host {_shown(host)} (it "
                       "answers for 127.0.0.1, localhost, [::1] and the names given with "
                       "--allowed-host or QUARTERCAR_ALLOWED_HOSTS)")
    if not websocket and method.upper() in SAFE_METHODS:
        return None
    web_scheme = {"ws": "http", "wss": "https"}.get(scheme, scheme)
    origin = seen.get("origin", [None])[0]
    if origin is not None:
        own_port = DEFAULT_PORTS.get(web_scheme, 0) if port is None else port
        try:
            given = parse_origin(origin)
        except ValueError:
            given = None
        own = given is not None and (given[0], given[2]) == (web_scheme, own_port) \
            and given[1] in policy.hosts
        if given is None or not (own or given in policy.origins):
            return Refusal(403, f"a page of the origin {_shown(origin)} may not change the "
                           "rig or read its stream: only this server's own pages may (add "
                           "an origin with --allowed-origin or QUARTERCAR_ALLOWED_ORIGINS)")
    if seen.get("sec-fetch-site", [""])[0].strip().lower() == "cross-site":
        return Refusal(403, "a cross-site request (Sec-Fetch-Site: cross-site) may not change "
                       "the rig or read its stream")
    if websocket or path == ESTOP_PATH or not _has_body(headers):
        return None
    content_type = seen.get("content-type", [""])[0]
    if content_type.partition(";")[0].strip().lower() != "application/json":
        return Refusal(415, "a request that changes the rig takes a JSON body (Content-Type: "
                       f"application/json), got {_shown(content_type) if content_type else 'none'}")
    return None


def _has_body(headers: Sequence[tuple[str, str]]) -> bool:
    for name, value in headers:
        if name == "transfer-encoding" or (name == "content-length" and value.strip() != "0"):
            return True
    return False


class OriginGuard:
    """Pure-ASGI middleware applying `check` to every HTTP request and WebSocket handshake.

    A refused HTTP request gets the status with ``{"detail": …}`` (JSON), its body unread; a
    refused handshake is rejected before accept, with the HTTP status and detail where the
    server supports the ASGI "websocket.http.response" extension (uvicorn does), else closed
    with code 4000 + status."""

    def __init__(self, app: ASGIApp, policy: Policy) -> None:
        self.app = app
        self.policy = policy

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = [(k.decode("latin-1").lower(), v.decode("latin-1"))
                   for k, v in scope["headers"]]
        websocket = scope["type"] == "websocket"
        refusal = check(scope.get("method", "GET"), scope["path"], headers, self.policy,
                        scheme=scope.get("scheme", "http"), websocket=websocket)
        if refusal is None:
            await self.app(scope, receive, send)
        elif websocket:
            await _refuse_websocket(refusal, scope, receive, send)
        else:
            await _respond(refusal, send, "http.response")


async def _respond(refusal: Refusal, send: Send, prefix: str) -> None:
    body = json.dumps({"detail": refusal.detail}).encode()
    await send({"type": f"{prefix}.start", "status": refusal.status,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode())]})
    await send({"type": f"{prefix}.body", "body": body})


async def _refuse_websocket(refusal: Refusal, scope: Scope, receive: Receive, send: Send) -> None:
    message = await receive()
    if message["type"] != "websocket.connect":
        return
    if "websocket.http.response" in scope.get("extensions", {}):
        await _respond(refusal, send, "websocket.http.response")
    else:
        await send({"type": "websocket.close", "code": 4000 + refusal.status,
                    "reason": refusal.detail[:120]})


def install_guard(app: Starlette, settings: Settings) -> None:
    """Add `OriginGuard` as the app's outermost middleware: call it after every other
    ``add_middleware`` (Starlette runs the last added first)."""
    policy = Policy.build(settings.host, settings.allowed_hosts, settings.allowed_origins)
    app.add_middleware(OriginGuard, policy=policy)
