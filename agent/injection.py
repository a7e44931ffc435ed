"""The fault injection's timing and dice as pure logic (now [ns] as an argument, no clock
inside): Injector draws the drops from the seed and schedules the one stall, DelayLine holds
the delayed sends. agent.loop applies them; agent.faults.Faults is what they are made from."""

from __future__ import annotations

import heapq
from typing import Generic, TypeVar

import numpy as np

from agent.faults import Faults

NS_PER_S = 1_000_000_000
NS_PER_MS = 1_000_000

Item = TypeVar("Item")


class DelayLine(Generic[Item]):
    """One queue of datagrams, each due ``delay_ns`` after it was put in: out in the order in,
    none held up by the one before it (a datagram put at t leaves at t + delay_ns)."""

    def __init__(self, delay_ns: int) -> None:
        self.delay_ns = delay_ns
        self._heap: list[tuple[int, int, Item]] = []  # (due, order, item)
        self._order = 0

    def __len__(self) -> int:
        return len(self._heap)

    def put(self, now: int, item: Item) -> None:
        heapq.heappush(self._heap, (now + self.delay_ns, self._order, item))
        self._order += 1

    @property
    def next_due(self) -> int | None:
        """When the first datagram is due [ns], None when empty."""
        return self._heap[0][0] if self._heap else None

    def take_due(self, now: int) -> list[Item]:
        """The datagrams due at ``now``, in the order they were put in."""
        out = []
        while self._heap and self._heap[0][0] <= now:
            out.append(heapq.heappop(self._heap)[2])
        return out


class Injector:
    """The timing and the dice of ``faults``: drops drawn from its seed, the one stall.

    The stall is scheduled by the first valid command (``on_command(now)``): due
    stall_after_s later; ``stall_due(now)`` says once that it has come, then never again.
    """

    def __init__(self, faults: Faults) -> None:
        self.faults = faults
        rng_in, rng_out = (np.random.default_rng(s)
                           for s in np.random.SeedSequence(faults.seed).spawn(2))
        self._rng_in = rng_in if faults.drop > 0 else None
        self._rng_out = rng_out if faults.drop > 0 else None
        self.delay_ns = round(faults.delay_ms * NS_PER_MS)
        self.stall_ns = 0 if faults.stall_ms is None else round(faults.stall_ms * NS_PER_MS)
        self._stall_after_ns = (None if faults.stall_after_s is None
                                else round(faults.stall_after_s * NS_PER_S))
        self._stall_at: int | None = None

    def drop_in(self) -> bool:
        """Whether the datagram just received is lost (drawn from the seed)."""
        return self._rng_in is not None and self._rng_in.random() < self.faults.drop

    def drop_out(self) -> bool:
        """Whether the datagram about to be sent is lost (drawn from the seed)."""
        return self._rng_out is not None and self._rng_out.random() < self.faults.drop

    def on_command(self, now: int) -> None:
        """A valid command at ``now``: the first one schedules the stall."""
        if self._stall_after_ns is not None:
            self._stall_at = now + self._stall_after_ns
            self._stall_after_ns = None

    @property
    def stall_at(self) -> int | None:
        """When the stall is due [ns]: None before the first command, and once it came."""
        return self._stall_at

    def stall_due(self, now: int) -> bool:
        """True once, at the first call at or after the stall's time."""
        if self._stall_at is None or now < self._stall_at:
            return False
        self._stall_at = None
        return True
