"""The agent's safety as a pure state machine: the watchdog, the limit latch, the e-stop.

No socket and no clock: every method takes the time ``now`` [ns, the agent's monotonic clock,
non-decreasing] and returns a Verdict, what the actuator must be from ``now`` on (duty in
[−1, 1], driver enabled or not) and why (its Mode). The UDP loop (agent.loop) applies it.

    on_command(now, duty, enable, estop, watchdog_ms)
        a valid command. The driver runs (duty applied, driver enabled) iff
        enable ∧ ¬estop ∧ ¬limit latched; running arms the watchdog:
        deadline = now + min(watchdog_ms, max_watchdog_ms)·10⁶ ns.
    on_reading(now, limit_tripped)
        the backend's reading. A tripped limit latches (and cuts a running driver); the latch
        is released by a clear reading while the last command has enable clear.
    on_tick(now)
        the loop woke up. Once now ≥ deadline the driver is cut (duty 0, disabled): the
        watchdog trip, reported once by the next take_status.

Every method first looks at the watchdog, so a deadline that passed before an event trips
before the event is applied, whatever order the loop notices them in. The e-stop is not latched
here: each command's flag holds the driver off, and the server decides when to leave an e-stop
(docs/safety.md §The e-stop, docs/agents.md §Safety).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

NS_PER_MS = 1_000_000


class Mode(StrEnum):
    """Why the actuator is as it is; also the "state" of the agent's JSON log."""

    LISTENING = "listening"
    """No command yet: duty 0, driver disabled."""
    COMMANDING = "commanding"
    """The last command's duty, driver enabled, until its watchdog expires."""
    IDLE = "idle"
    """The last command had enable clear."""
    ESTOP = "estop"
    """The last command had the e-stop flag."""
    LIMIT_TRIP = "limit_trip"
    """A reading tripped a limit and no enable-clear command has found it clear since."""
    WATCHDOG_TRIP = "watchdog_trip"
    """The last command's watchdog expired before the next command came."""


@dataclass(frozen=True)
class WatchdogTrip:
    """The watchdog expired: ``since_ns`` after the last command, whose watchdog it was."""

    since_ns: int
    watchdog_ms: int


@dataclass(frozen=True)
class Verdict:
    """What the actuator must be from the event on (duty 0 unless enabled), and why.

    watchdog_trip: the watchdog expired at this call. limit_latched: this call's reading
    latched the limit. cut: this call disabled a driver that was running.
    """

    duty: float
    enabled: bool
    mode: Mode
    watchdog_trip: WatchdogTrip | None = None
    limit_latched: bool = False
    cut: bool = False


@dataclass(frozen=True)
class Status:
    """The safety flags of the sample that answers a command (wire.qcr2 ST_* flags)."""

    watchdog_tripped: bool
    """The watchdog expired since the last sample (reported once)."""
    limit_tripped: bool
    estopped: bool
    driver_enabled: bool


class Safety:
    """The state machine of the module doc; ``max_watchdog_ms`` caps a command's watchdog."""

    def __init__(self, max_watchdog_ms: int) -> None:
        if isinstance(max_watchdog_ms, bool) or not isinstance(max_watchdog_ms, int) \
                or max_watchdog_ms < 1:
            raise ValueError(f"max_watchdog_ms must be an int >= 1, got {max_watchdog_ms!r}")
        self.max_watchdog_ms = max_watchdog_ms
        self._commanded = False
        self._enable = False
        self._estop = False
        self._duty = 0.0
        self._running = False
        self._latched = False
        self._watchdog_expired = False
        self._deadline: int | None = None
        self._watchdog_ms = 0
        self._last_command = 0
        self._trip_unreported = False

    # --- what the loop needs to know ------------------------------------------------------

    @property
    def deadline_ns(self) -> int | None:
        """When the watchdog cuts the running driver [ns], None when nothing runs."""
        return self._deadline

    @property
    def watchdog_ms(self) -> int:
        """The watchdog the last command got [ms]: its own, capped at max_watchdog_ms."""
        return self._watchdog_ms

    @property
    def mode(self) -> Mode:
        """Why the actuator is as it is now (precedence: e-stop, limit, listening, watchdog,
        idle; commanding while the driver runs)."""
        if self._running:
            return Mode.COMMANDING
        if self._commanded and self._estop:
            return Mode.ESTOP
        if self._latched:
            return Mode.LIMIT_TRIP
        if not self._commanded:
            return Mode.LISTENING
        if self._watchdog_expired:
            return Mode.WATCHDOG_TRIP
        return Mode.IDLE

    def outputs(self, watchdog_trip: WatchdogTrip | None = None, *, limit_latched: bool = False,
                cut: bool = False) -> Verdict:
        """The actuator as it must be now (duty 0 unless running), with this call's events."""
        return Verdict(self._duty if self._running else 0.0, self._running, self.mode,
                       watchdog_trip, limit_latched, cut)

    # --- events ---------------------------------------------------------------------------

    def on_tick(self, now: int) -> Verdict:
        """The loop woke up at ``now``; cuts the driver if its watchdog has expired."""
        trip = self._expire(now)
        return self.outputs(trip, cut=trip is not None)

    def on_command(self, now: int, *, duty: float, enable: bool, estop: bool,
                   watchdog_ms: int) -> Verdict:
        """A valid command at ``now``: duty in [−1, 1], its flags, its watchdog [ms]."""
        trip = self._expire(now)
        self._commanded = True
        self._enable, self._estop = enable, estop
        self._last_command = now
        self._watchdog_expired = False
        self._running = enable and not estop and not self._latched
        self._duty = duty if self._running else 0.0
        self._watchdog_ms = min(watchdog_ms, self.max_watchdog_ms)
        self._deadline = now + self._watchdog_ms * NS_PER_MS if self._running else None
        return self.outputs(trip)

    def on_reading(self, now: int, limit_tripped: bool) -> Verdict:
        """The backend's reading at ``now``: whether a limit (end stop, driver fault) tripped."""
        trip = self._expire(now)
        latched_now = limit_tripped and not self._latched
        cut = False
        if latched_now:
            self._latched = True
            cut = self._running
            self._cut()
        elif self._latched and self._commanded and not self._enable and not limit_tripped:
            self._latched = False  # acknowledged by an enable-clear command, and clear
        return self.outputs(trip, limit_latched=latched_now, cut=cut or trip is not None)

    def take_status(self) -> Status:
        """The flags of the sample sent now; a watchdog trip is reported in one sample only."""
        status = Status(watchdog_tripped=self._trip_unreported, limit_tripped=self._latched,
                        estopped=self._commanded and self._estop,
                        driver_enabled=self._running)
        self._trip_unreported = False
        return status

    # --- transitions ----------------------------------------------------------------------

    def _expire(self, now: int) -> WatchdogTrip | None:
        """The watchdog trip if the deadline has passed at ``now`` (the driver is cut)."""
        if self._deadline is None or now < self._deadline:
            return None
        self._cut()
        self._watchdog_expired = True
        self._trip_unreported = True
        return WatchdogTrip(since_ns=now - self._last_command, watchdog_ms=self._watchdog_ms)

    def _cut(self) -> None:
        self._running = False
        self._duty = 0.0
        self._deadline = None
