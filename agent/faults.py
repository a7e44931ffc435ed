"""Fault injection of the rig agent: a bad link or a hung board on demand (docs/agents.md
§Fault injection). Validated here; agent.injection times it, agent.loop applies it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sim import validate
from sim.errors import ParameterError

DELAY_MS_MAX = 1000.0
STALL_AFTER_S_MAX = 86400.0
STALL_MS_MAX = 10000.0
SEED_MAX = 2**63 - 1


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

