"""The server's link watchdog for a run on a network rig: a pure state machine.

Nothing here reads a clock or a socket; the run (server.netrun) passes the time and what
the link received, once per tick:

    dog = LinkWatchdog(timeout_s)              # the rig file's link.server_watchdog_ms
    every tick:
        verdict = dog.tick(now_s, flags)       # flags: the newest valid sample's, or None
        ... compute the tick (FRESH: on the sample; STALE: the last one held) ...
        dog.sent(now_s, estop)                 # a command left (estop: with the e-stop bit)
    dog.end()                                  # the run ended

A command opens a wait (from the first command after the last sample); any valid sample
closes it. Verdicts, the first that applies:
 1. ENDED: the run already ended (a terminal verdict came, or `end`): nothing more to do;
 2. no sample this tick, a wait open for longer than timeout_s → SILENT (the run fails:
    "rig watchdog", the agent is sent an e-stop);
 3. no sample this tick → STALE (the last sample is held, the tick is marked stale);
 4. the sample says the agent's own watchdog tripped → AGENT_WATCHDOG (the run fails);
 5. the sample says a limit cut the actuator → RIG_LIMIT (the run fails);
 6. the sample says the rig is e-stopped and the server never sent an e-stop → RIG_ESTOP
    (this tick is computed with the actuator at zero, then the run ends ESTOPPED);
 7. else FRESH.
2, 4, 5 and 6 are terminal: every later tick is ENDED. The wait is timed from the first
command left unanswered, not from the last sample, so a server that was late itself (its
ticks show as lateness, and it sent nothing meanwhile) does not blame the rig. A stale or
replayed datagram never reaches here (the link drops it as old): it does not close a wait.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


class LinkVerdict(Enum):
    FRESH = "fresh"
    STALE = "stale"
    SILENT = "silent"
    AGENT_WATCHDOG = "agent_watchdog"
    RIG_LIMIT = "rig_limit"
    RIG_ESTOP = "rig_estop"
    ENDED = "ended"

    @property
    def terminal(self) -> bool:
        """The run ends on this verdict."""
        return self in _TERMINAL


_TERMINAL = frozenset({LinkVerdict.SILENT, LinkVerdict.AGENT_WATCHDOG, LinkVerdict.RIG_LIMIT,
                       LinkVerdict.RIG_ESTOP, LinkVerdict.ENDED})


@dataclass(frozen=True)
class SampleFlags:
    """The status bits of a sample the link accepted (wire.qcr2.messages.Sample's)."""

    watchdog_tripped: bool = False
    limit_tripped: bool = False
    estopped: bool = False


class LinkWatchdog:
    """The server side of the link's watchdog (module docstring); times in seconds."""

    def __init__(self, timeout_s: float) -> None:
        if not timeout_s > 0.0:
            raise ValueError(f"the watchdog's timeout must be positive, got {timeout_s!r}")
        self.timeout_s = timeout_s
        self.waiting_since_s: float | None = None
        """When the oldest command with no sample after it was sent; None: none is."""
        self.estop_sent = False
        self.ended = False
        self.verdict: LinkVerdict | None = None
        """The terminal verdict that ended the run, if one did."""

    def silent_for_s(self, now_s: float) -> float:
        """How long the open wait has lasted at now_s (0 with none open) [s]."""
        return 0.0 if self.waiting_since_s is None else now_s - self.waiting_since_s

    def tick(self, now_s: float, flags: SampleFlags | None) -> LinkVerdict:
        """The verdict of a tick at now_s, flags the newest valid sample since the last
        tick's (None: none came)."""
        if self.ended:
            return LinkVerdict.ENDED
        if flags is None:
            if self.silent_for_s(now_s) > self.timeout_s:
                return self._end(LinkVerdict.SILENT)
            return LinkVerdict.STALE
        self.waiting_since_s = None
        if flags.watchdog_tripped:
            return self._end(LinkVerdict.AGENT_WATCHDOG)
        if flags.limit_tripped:
            return self._end(LinkVerdict.RIG_LIMIT)
        if flags.estopped and not self.estop_sent:
            return self._end(LinkVerdict.RIG_ESTOP)
        return LinkVerdict.FRESH

    def sent(self, now_s: float, estop: bool = False) -> None:
        """A command left at now_s (with the e-stop bit if estop): a wait opens if none is."""
        if self.waiting_since_s is None:
            self.waiting_since_s = now_s
        self.estop_sent = self.estop_sent or estop

    def end(self) -> None:
        """The run ended another way (e-stop, link health, its end): ENDED from now on."""
        self.ended = True

    def _end(self, verdict: LinkVerdict) -> LinkVerdict:
        self.ended = True
        self.verdict = verdict
        return verdict
