"""The stream hub: one bounded outbox per WebSocket client, fed once per frame.

A frame is encoded once (wire.qcs1) and the same bytes object goes to every client.
Each client has its own outbox and its own sender task, so a slow or stuck client only ever
delays itself: when its outbox holds `limit` sample frames, the oldest sample frame is
dropped and counted (whole frames, never part of one; the gap shows in the frame indices).
Text messages (hello, run_started, events) are never dropped; stats and the replies to a
client's own messages (pong, error) are skipped for a client whose outbox is full, so a
client that sends but never reads cannot grow its outbox without bound. What a client sends
is rate-limited by server.stream (server.ratelimit); the messages ignored are counted here.

All methods run on the event loop's thread; other threads hand work over with
``loop.call_soon_threadsafe`` (see server.pump).
"""

from __future__ import annotations

import asyncio
import itertools
from collections import deque
from dataclasses import dataclass, field

Item = bytes | str


@dataclass
class Client:
    """One connection's outbox and counters."""

    id: int
    limit: int
    outbox: deque[Item] = field(default_factory=deque)
    frames_in_outbox: int = 0
    frames_sent: int = 0
    frames_dropped: int = 0
    messages_ignored: int = 0
    ready: asyncio.Event = field(default_factory=asyncio.Event)
    closed: bool = False

    def push(self, item: Item) -> None:
        if isinstance(item, bytes):
            if self.frames_in_outbox >= self.limit:
                self._drop_oldest_frame()
            self.frames_in_outbox += 1
        self.outbox.append(item)
        self.ready.set()

    def reply(self, text: str) -> None:
        """A reply to the client's own message (pong, error), skipped while the outbox holds
        `limit` items or more."""
        if len(self.outbox) < self.limit:
            self.push(text)

    def _drop_oldest_frame(self) -> None:
        for i, queued in enumerate(self.outbox):
            if isinstance(queued, bytes):
                del self.outbox[i]
                self.frames_in_outbox -= 1
                self.frames_dropped += 1
                return

    async def next_item(self) -> Item | None:
        """The next item to send, waiting for one; None once the client is closed."""
        while not self.outbox:
            if self.closed:
                return None
            self.ready.clear()
            await self.ready.wait()
        item = self.outbox.popleft()
        if isinstance(item, bytes):
            self.frames_in_outbox -= 1
        return item

    def sent(self, item: Item) -> None:
        if isinstance(item, bytes):
            self.frames_sent += 1

    def close(self) -> None:
        self.closed = True
        self.ready.set()


class StreamHub:
    """The set of connected clients; broadcast of frames and messages."""

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self.clients: dict[int, Client] = {}
        self._ids = itertools.count(1)

    def connect(self) -> Client:
        client = Client(id=next(self._ids), limit=self.limit)
        self.clients[client.id] = client
        return client

    def disconnect(self, client: Client) -> None:
        client.close()
        self.clients.pop(client.id, None)

    def broadcast(self, item: Item) -> None:
        for client in self.clients.values():
            client.push(item)

    def broadcast_stats(self, text: str) -> None:
        """A periodic stats message, skipped for a client that is not keeping up (so a stuck
        client's outbox cannot grow without bound)."""
        for client in self.clients.values():
            if client.frames_in_outbox < client.limit:
                client.push(text)

    def stats(self) -> list[dict[str, int]]:
        return [{"id": c.id, "frames_sent": c.frames_sent, "frames_dropped": c.frames_dropped,
                 "messages_ignored": c.messages_ignored} for c in self.clients.values()]

    def close_all(self) -> None:
        for client in list(self.clients.values()):
            self.disconnect(client)
