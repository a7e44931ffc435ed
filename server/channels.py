"""Which columns a run carries, with their units: the simulator's `sim.simulator.COLUMNS`, or
a network rig's `sim.rigloop.RIG_COLUMNS` (those plus the rig's own: `stale` and the true
states it reports). The store records a run's channels, the stream's `hello` and
`run_started` announce them (docs/stream-protocol.md §hello), and a sample frame carries one
value per channel, in this order."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from sim.rigloop import RIG_COLUMNS, RIG_UNITS
from sim.simulator import COLUMNS, UNITS


@dataclass(frozen=True)
class Channels:
    """An ordered set of channel names and their units (SI, "1" for a ratio or a flag)."""

    names: tuple[str, ...]
    units: tuple[str, ...]

    def __post_init__(self) -> None:
        if len(self.names) != len(self.units):
            raise ValueError(f"{len(self.names)} channel names but {len(self.units)} units")
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"channel names must be distinct, got {self.names}")

    def __len__(self) -> int:
        return len(self.names)

    @classmethod
    def of(cls, names: Sequence[str]) -> Channels:
        """The channels named, with their units (KeyError for a name neither the simulator
        nor a network rig has)."""
        return cls(tuple(names), tuple(RIG_UNITS[name] for name in names))


SIMULATED = Channels(tuple(COLUMNS), tuple(UNITS[c] for c in COLUMNS))
"""A simulated run's channels: sim.simulator.COLUMNS."""
NETWORK_RIG = Channels(tuple(RIG_COLUMNS), tuple(RIG_UNITS[c] for c in RIG_COLUMNS))
"""A network-rig run's channels: sim.rigloop.RIG_COLUMNS."""


def for_rig(network: bool) -> Channels:
    """The channels a run on this server's rig carries."""
    return NETWORK_RIG if network else SIMULATED
