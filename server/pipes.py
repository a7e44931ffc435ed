"""Framed, non-blocking pipes between the loop process (server.loopprocess) and the web
process (server.worker).

A frame is an 8-byte little-endian length and a pickle. `Outbox.put` never blocks: what the
pipe cannot take now waits in the outbox, in order, and `flush` writes what the pipe takes,
at most FLUSH_BYTES per call (the loop flushes once per tick; why this and not
``Connection.send`` or ``multiprocessing.Queue``: docs/design/loop-process.md §Transport).
`Outbox.pending_bytes` is what waits; the loop ends a run once it passes MAX_BACKLOG_BYTES
(the web side is then too far behind), so the backlog stays bounded.
`Inbox.read` returns the whole frames there, unpickled, waiting up to a timeout for the
first. POSIX only (the fd transport).
"""

from __future__ import annotations

import collections
import os
import pickle
import struct
import time
from multiprocessing.connection import Connection, wait
from typing import Any

FLUSH_BYTES = 32768
"""At most this much is written to the message pipe per tick (a catch-up write costs time)."""
MAX_BACKLOG_BYTES = 16 * 2**20
"""The loop ends a run when more than this waits in its message outbox [bytes] (about 90 s
of rows of 22 float64 columns at 1 kHz, with their framing)."""
_HEADER = struct.Struct("<Q")


class Outbox:
    """Frames written to a non-blocking pipe; what it cannot take now waits here, in order.
    `put` never blocks; `flush` writes what the pipe takes, up to `limit` bytes."""

    def __init__(self, conn: Connection) -> None:
        self._conn = conn  # keeps the fd open
        self.fd = conn.fileno()
        os.set_blocking(self.fd, False)
        self._chunks: collections.deque[memoryview] = collections.deque()
        self.pending_bytes = 0
        """Bytes waiting in the outbox (put, not yet written to the pipe)."""

    @property
    def pending(self) -> bool:
        return bool(self._chunks)

    def put(self, message: object) -> None:
        data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
        self._chunks.append(memoryview(_HEADER.pack(len(data)) + data))
        self.pending_bytes += _HEADER.size + len(data)

    def flush(self, limit: int = FLUSH_BYTES) -> None:
        """Raises BrokenPipeError when the reader is gone."""
        while self._chunks and limit > 0:
            chunk = self._chunks[0]
            try:
                n = os.write(self.fd, chunk[:limit])
            except BlockingIOError:
                return
            limit -= n
            self.pending_bytes -= n
            if n == len(chunk):
                self._chunks.popleft()
            else:
                self._chunks[0] = chunk[n:]


class Inbox:
    """The reading end of an Outbox: whole frames, unpickled, in order."""

    def __init__(self, conn: Connection) -> None:
        self.conn = conn
        self._fd = conn.fileno()
        os.set_blocking(self._fd, False)
        self._buf = bytearray()
        self.eof = False

    def read(self, timeout_s: float) -> list[Any]:
        """The messages there now, waiting up to timeout_s for the first."""
        deadline = time.perf_counter() + max(0.0, timeout_s)
        while True:
            self._fill()
            out = self._parse()
            remaining = deadline - time.perf_counter()
            if out or self.eof or remaining <= 0:
                return out
            wait([self.conn], remaining)

    def _fill(self) -> None:
        while not self.eof and len(self._buf) < 1 << 24:
            try:
                data = os.read(self._fd, 1 << 20)
            except BlockingIOError:
                return
            self.eof = not data
            self._buf += data

    def _parse(self) -> list[Any]:
        out, at, size = [], 0, len(self._buf)
        while size - at >= _HEADER.size:
            (n,) = _HEADER.unpack_from(self._buf, at)
            if size - at - _HEADER.size < n:
                break
            at += _HEADER.size
            out.append(pickle.loads(self._buf[at:at + n]))
            at += n
        del self._buf[:at]
        return out
