"""uvicorn's WebSocket protocol, made fair to the event loop: a flooding client is parsed a
slice at a time and, once the app closes it for flooding, not parsed at all.

    quartercar serve  ->  uvicorn.run(..., ws="server.wsprotocol:FairWebSocketProtocol")

uvicorn's sans-I/O WebSocket protocol (``WebSocketsSansIOProtocol``) parses everything a
read returns in one ``data_received`` call, on the event loop: up to 256 KiB, about 8000
ping frames at about 14 µs each (websockets' parser, measured on the development VM), so
one read of a flooding client held the event loop for some 100 ms. And after the app closes
a connection, it goes on reading and parsing, to discard, everything the client still sends
until the client's close reply arrives: a client that floods has megabytes in the socket
buffers by then, seconds of parsing. Both delayed the e-stop's request and the other
clients' frames (docs/safety.md, the e-stop).

This subclass changes two things and nothing else:
- `data_received` parses at most SLICE_BYTES per event-loop turn; the rest waits in a
  backlog (reading paused while it holds more than BACKLOG_BYTES), so other callbacks run
  between slices, and the app's rate limit (server.ratelimit) sees a flood after about one
  slice;
- when the app sends a close with code CUT_CODE (1008: server.stream closes a flooding
  client so), reading stops at once, the backlog is dropped and the connection is closed
  CUT_GRACE_S later, whatever the client sends meanwhile. The client has the close frame
  with its code and reason first.
"""

from __future__ import annotations

from typing import Any

from uvicorn._types import ASGISendEvent
from uvicorn.protocols.websockets.websockets_sansio_impl import WebSocketsSansIOProtocol

from server.ratelimit import CLOSE_CODE

SLICE_BYTES = 4096
"""Most bytes of one client parsed per event-loop turn (about 180 ping frames, 3 ms)."""
BACKLOG_BYTES = 65536
"""Above this many unparsed bytes, reading from the client pauses until they are parsed."""
CUT_CODE = CLOSE_CODE
CUT_GRACE_S = 1.0
"""After a close for flooding, how long the client has to read the close frame."""


class FairWebSocketProtocol(WebSocketsSansIOProtocol):
    """``WebSocketsSansIOProtocol`` with sliced parsing and a hard close after a 1008."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._backlog = bytearray()
        self._feeding = False  # a slice is scheduled
        self._cut = False  # closed for flooding: read nothing more

    def data_received(self, data: bytes) -> None:
        if self._cut:
            return
        self._backlog += data
        if not self._feeding:
            self._feed()

    def _feed(self) -> None:
        self._feeding = False
        if self._cut or self.transport.is_closing():
            self._backlog.clear()
            return
        chunk = bytes(self._backlog[:SLICE_BYTES])
        del self._backlog[:SLICE_BYTES]
        super().data_received(chunk)
        if self._backlog and not self._cut:
            if len(self._backlog) > BACKLOG_BYTES:
                self.transport.pause_reading()
            self._feeding = True
            self.loop.call_soon(self._feed)
        elif not self.read_paused and not self._cut and not self.transport.is_closing():
            self.transport.resume_reading()  # the backlog is parsed: read again

    async def send(self, message: ASGISendEvent) -> None:
        await super().send(message)
        if (message["type"] == "websocket.close" and message.get("code") == CUT_CODE
                and self.handshake_complete and self.close_sent and not self._cut):
            self._cut = True
            self._backlog.clear()
            if not self.transport.is_closing():
                self.transport.pause_reading()
            if self.close_timer is not None:
                self.close_timer.cancel()
            self.close_timer = self.loop.call_later(CUT_GRACE_S, self.transport.close)
