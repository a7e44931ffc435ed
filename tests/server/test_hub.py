"""The stream hub: per-client bounded outboxes, whole-frame drops, events never dropped,
replies skipped for a client that does not read."""

from __future__ import annotations

import asyncio

from server.hub import StreamHub


def frame(i: int) -> bytes:
    return b"QCS1" + i.to_bytes(4, "little")


def test_a_full_outbox_drops_its_oldest_frames_and_counts_them() -> None:
    hub = StreamHub(limit=3)
    slow = hub.connect()
    hub.broadcast('{"type": "hello"}')
    for i in range(10):
        hub.broadcast(frame(i))
    hub.broadcast('{"type": "event"}')
    assert slow.frames_dropped == 7
    assert list(slow.outbox) == ['{"type": "hello"}', frame(7), frame(8), frame(9),
                                 '{"type": "event"}']


def test_one_slow_client_does_not_affect_another() -> None:
    async def scenario() -> tuple[list[bytes | str], int]:
        hub = StreamHub(limit=4)
        stuck = hub.connect()  # never read
        fast = hub.connect()
        got: list[bytes | str] = []

        async def reader() -> None:
            while True:
                item = await fast.next_item()
                if item is None:
                    return
                fast.sent(item)
                got.append(item)

        task = asyncio.create_task(reader())
        for i in range(100):
            hub.broadcast(frame(i))
            await asyncio.sleep(0)
        hub.disconnect(fast)
        await task
        return got, stuck.frames_dropped

    got, dropped = asyncio.run(scenario())
    assert got == [frame(i) for i in range(100)]
    assert dropped == 96


def test_stats_list_every_client_with_its_counters() -> None:
    hub = StreamHub(limit=2)
    a, b = hub.connect(), hub.connect()
    for i in range(5):
        hub.broadcast(frame(i))
    a.sent(a.outbox.popleft())
    b.messages_ignored = 7
    assert hub.stats() == [
        {"id": a.id, "frames_sent": 1, "frames_dropped": 3, "messages_ignored": 0},
        {"id": b.id, "frames_sent": 0, "frames_dropped": 3, "messages_ignored": 7}]
    hub.disconnect(a)
    assert [c["id"] for c in hub.stats()] == [b.id]


def test_replies_are_skipped_while_the_outbox_is_full_and_events_never() -> None:
    hub = StreamHub(limit=3)
    c = hub.connect()
    c.reply('{"type": "pong"}')
    hub.broadcast(frame(0))
    c.reply('{"type": "pong"}')
    assert list(c.outbox) == ['{"type": "pong"}', frame(0), '{"type": "pong"}']
    c.reply('{"type": "pong"}')  # three items queued: a client that sends but never reads
    hub.broadcast('{"type": "event"}')  # an event still goes
    assert list(c.outbox) == ['{"type": "pong"}', frame(0), '{"type": "pong"}',
                              '{"type": "event"}']
    c.outbox.popleft()
    c.outbox.popleft()  # two fewer: room for a reply again
    c.reply('{"type": "pong"}')
    assert list(c.outbox)[-1] == '{"type": "pong"}'
