"""The e-stop latch of a run: a pure state machine, fed by the loop once per tick.

Nothing here reads a clock or shared memory; the loop process passes what it read:

    latch = EstopLatch(seq_at_start)           # the press counter when the run was asked
    every tick, right before stepping:
        press = latch.check(seq, pressed_at_s, tick_start_s)
        press is not None: compute this tick with the actuator at zero, then end the run
                           ESTOPPED; press.latency_s = tick_start_s − pressed_at_s (≥ 0)
    latch.end()                                # the run ended (any way): nothing latches now

States: ARMED → LATCHED (the first tick that sees the counter differ from seq_at_start;
`check` returns the press once) → ENDED; ARMED → ENDED when the run ends otherwise. A press
before the run was asked (seq_at_start already counts it) never stops it; any number of
presses between two ticks is one e-stop, acted on at the next tick, with the latest press's
time (the counter is compared, not counted). After LATCHED or ENDED `check` returns None:
the loop acts on a press once and a later press cannot restart anything.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


class LatchState(Enum):
    ARMED = "armed"
    LATCHED = "latched"
    ENDED = "ended"


@dataclass(frozen=True)
class Press:
    """The press a tick acts on: the counter's value, its time and the tick's start [s]."""

    seq: float
    pressed_at_s: float
    tick_start_s: float

    @property
    def latency_s(self) -> float:
        """Press to the start of the tick computed with the actuator at zero [s], ≥ 0 (a
        press stamped a little after the tick read the counter counts 0)."""
        return max(0.0, self.tick_start_s - self.pressed_at_s)


class EstopLatch:
    """One run's e-stop latch (module docstring)."""

    def __init__(self, seq_at_start: float) -> None:
        self.seq_at_start = seq_at_start
        self.state = LatchState.ARMED
        self.press: Press | None = None

    def check(self, seq: float, pressed_at_s: float, tick_start_s: float) -> Press | None:
        """The press this tick must act on (the first tick to see a new counter value), or
        None: no new press, or the latch has already latched or ended."""
        if self.state is not LatchState.ARMED or seq == self.seq_at_start:
            return None
        self.state = LatchState.LATCHED
        self.press = Press(seq, pressed_at_s, tick_start_s)
        return self.press

    def end(self) -> None:
        """The run is over: a press from now on is no run's."""
        self.state = LatchState.ENDED

    @property
    def latched(self) -> bool:
        """The run was e-stopped (and must end after the tick that acted on it)."""
        return self.press is not None
