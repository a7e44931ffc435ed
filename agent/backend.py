"""The rig's I/O behind the agent: the Backend interface and the Reading it returns.

Two backends implement it: agent.virtual (the simulated rig) and agent.sysfs (a board's PWM,
GPIO and ADC). ``now_s`` [s] is the agent's monotonic clock, non-decreasing between calls.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from wire.qcr2 import Truth


@dataclass(frozen=True)
class Reading:
    """What a backend read: counts [ADC codes], one per channel in `channels` order."""

    counts: tuple[int, ...]
    stale: bool = False
    """No fresh conversion since the last reading: the counts repeat old values."""
    limit_tripped: bool = False
    """A hardware or agent-side limit cut the actuator (end stop, driver fault)."""
    truth: Truth | None = None
    """Simulation truth, virtual rig only."""


class Backend(Protocol):
    """The rig's I/O behind the agent: one actuator (duty, enable), optionally a road, ADC
    channels. now_s [s] is the agent's monotonic clock, non-decreasing between calls."""

    kind: str
    """"virtual" or "sysfs" (wire.qcr2.AGENT_KINDS)."""
    channels: tuple[str, ...]
    """Channel names for the hello, e.g. sim.calibration.RIG_CHANNELS."""
    adc_bits: int
    adc_range_V: float

    def actuate(self, now_s: float, duty: float, enabled: bool, road_m: float | None) -> None:
        """From now_s on: drive `duty` in [-1, 1] with the driver enabled, or (enabled False)
        zero duty with the driver disabled. road_m: road setpoint [m] or None (leave it)."""

    def read(self, now_s: float) -> Reading: ...

    def close(self) -> None:
        """Zero duty, driver disabled, release resources."""
