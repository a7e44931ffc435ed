"""Fault injection of the rig agent: a bad link or a hung board on demand (docs/agents.md
§Fault injection). Validated here (Faults); its timing is pure logic on the agent's clock
(Injector: now [ns] as an argument, no clock inside); agent.loop applies it."""

from __future__ import annotations

import heapq
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import numpy as np

from sim import validate
from sim.errors import ParameterError

DELAY_MS_MAX = 1000.0
STALL_AFTER_S_MAX = 86400.0
STALL_MS_MAX = 10000.0
SEED_MAX = 2**63 - 1
NS_PER_S = 1_000_000_000
NS_PER_MS = 1_000_000

Item = TypeVar("Item")


@dataclass(frozen=True)
class Faults:
    """Fault injection, to test a server against a bad link or a hung board.

    drop: fraction in [0, 1) of datagrams lost each way, independently (incoming before
    decoding, outgoing before sending), reproducible from seed. delay_ms in [0, 1000]: every
    outgoing datagram leaves that much later. stall_after_s, stall_ms (both or neither): once,
    stall_after_s [s] after the first valid command, the agent freezes for stall_ms [ms]
    (reads, sends and watches nothing); what arrived meanwhile is discarded as "stalled".
    """

    drop: float = 0.0
    delay_ms: float = 0.0
    stall_after_s: float | None = None
    stall_ms: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        checked: dict[str, Any] = {
            "drop": validate.number("drop", self.drop, 0.0, 1.0, hi_open=True),
            "delay_ms": validate.number("delay_ms", self.delay_ms, 0.0, DELAY_MS_MAX),
            "seed": validate.integer("seed", self.seed, 0, SEED_MAX),
        }
        if (self.stall_after_s is None) != (self.stall_ms is None):
            given, missing = (
                ("stall_ms", "stall_after_s (--stall-after S)") if self.stall_after_s is None
                else ("stall_after_s", "stall_ms (--stall-ms M)")
            )
            raise ParameterError(given, f"needs {missing} as well")
        if self.stall_after_s is not None:
            checked["stall_after_s"] = validate.number(
                "stall_after_s", self.stall_after_s, 0.0, STALL_AFTER_S_MAX)
            checked["stall_ms"] = validate.number(
                "stall_ms", self.stall_ms, 0.0, STALL_MS_MAX, lo_open=True)
        for name, value in checked.items():
            object.__setattr__(self, name, value)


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
