"""The agent's safety machine (agent/safety.py) on a fake clock: every transition, then every
ordering of command, sample, limit, stall, e-stop and release, with gaps before and after the
watchdog's expiry, against a reference written as conditions on the history of events.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import pytest

from agent.safety import Mode, Safety, Status, Verdict

MS = 1_000_000  # ns
T0 = 1_000 * MS  # the fake clock's start [ns]: any value, not 0
WATCHDOG_MS = 50
CAP_MS = 100
DUTY = 0.5


def command(safety: Safety, now: int, *, duty: float = DUTY, enable: bool = True,
            estop: bool = False, watchdog_ms: int = WATCHDOG_MS) -> Verdict:
    return safety.on_command(now, duty=duty, enable=enable, estop=estop, watchdog_ms=watchdog_ms)


def assert_zero(verdict: Verdict, mode: Mode) -> None:
    assert (verdict.duty, verdict.enabled, verdict.mode) == (0.0, False, mode)


# --- each transition -----------------------------------------------------------------------


def test_it_starts_listening_with_the_actuator_at_zero() -> None:
    safety = Safety(CAP_MS)
    assert_zero(safety.on_tick(T0), Mode.LISTENING)
    assert safety.deadline_ns is None
    assert safety.take_status() == Status(False, False, False, False)


def test_an_enabled_command_runs_its_duty_until_its_watchdog_expires() -> None:
    safety = Safety(CAP_MS)
    run = command(safety, T0)
    assert (run.duty, run.enabled, run.mode, run.watchdog_trip) == (DUTY, True, Mode.COMMANDING,
                                                                    None)
    assert safety.deadline_ns == T0 + WATCHDOG_MS * MS
    assert safety.on_tick(T0 + WATCHDOG_MS * MS - 1).enabled  # 1 ns before: still running
    trip = safety.on_tick(T0 + WATCHDOG_MS * MS)
    assert_zero(trip, Mode.WATCHDOG_TRIP)
    assert trip.cut and trip.watchdog_trip is not None
    assert (trip.watchdog_trip.since_ns, trip.watchdog_trip.watchdog_ms) == (WATCHDOG_MS * MS,
                                                                             WATCHDOG_MS)
    assert safety.deadline_ns is None
    later = safety.on_tick(T0 + 10 * WATCHDOG_MS * MS)  # tripped once, not again
    assert later.watchdog_trip is None and not later.cut
    assert_zero(later, Mode.WATCHDOG_TRIP)


def test_a_watchdog_trip_is_reported_in_one_status_only() -> None:
    safety = Safety(CAP_MS)
    command(safety, T0)
    safety.on_reading(T0, False)
    assert not safety.take_status().watchdog_tripped
    safety.on_tick(T0 + WATCHDOG_MS * MS)
    assert safety.take_status() == Status(True, False, False, False)
    assert safety.take_status() == Status(False, False, False, False)


def test_a_command_in_time_rearms_the_watchdog_a_late_one_trips_it_first() -> None:
    safety = Safety(CAP_MS)
    command(safety, T0)
    again = command(safety, T0 + 40 * MS)  # before the 50 ms
    assert again.enabled and again.watchdog_trip is None
    assert safety.deadline_ns == T0 + 90 * MS
    late = command(safety, T0 + 90 * MS)  # exactly at the deadline: the trip comes first
    assert late.enabled and late.mode is Mode.COMMANDING
    assert late.watchdog_trip is not None and late.watchdog_trip.since_ns == 50 * MS
    assert safety.take_status().watchdog_tripped


def test_the_agent_caps_the_watchdog_a_command_asks_for() -> None:
    safety = Safety(CAP_MS)
    command(safety, T0, watchdog_ms=1000)
    assert safety.watchdog_ms == CAP_MS and safety.deadline_ns == T0 + CAP_MS * MS
    assert safety.on_tick(T0 + CAP_MS * MS).watchdog_trip is not None
    command(safety, T0 + 200 * MS, watchdog_ms=20)  # below the cap: its own
    assert safety.deadline_ns == T0 + 220 * MS


def test_an_enable_clear_command_holds_the_driver_off_without_a_watchdog() -> None:
    safety = Safety(CAP_MS)
    command(safety, T0)
    assert_zero(command(safety, T0 + 10 * MS, duty=0.9, enable=False), Mode.IDLE)
    assert safety.deadline_ns is None
    assert safety.on_tick(T0 + 10_000 * MS).watchdog_trip is None


def test_an_estop_holds_the_driver_off_while_commands_say_so_and_does_not_latch() -> None:
    safety = Safety(CAP_MS)
    command(safety, T0)
    for k in (1, 2):
        stopped = command(safety, T0 + k * MS, estop=True)
        assert_zero(stopped, Mode.ESTOP)
        assert safety.deadline_ns is None
        safety.on_reading(T0 + k * MS, False)
        assert safety.take_status() == Status(False, False, True, False)
    resumed = command(safety, T0 + 3 * MS)  # the server left the e-stop
    assert resumed.enabled and resumed.mode is Mode.COMMANDING
    assert safety.take_status() == Status(False, False, False, True)


def test_a_limit_cuts_a_running_driver_and_latches_until_an_enable_clear_command_finds_it_clear(
        ) -> None:
    safety = Safety(CAP_MS)
    command(safety, T0)
    tripped = safety.on_reading(T0, True)
    assert_zero(tripped, Mode.LIMIT_TRIP)
    assert tripped.limit_latched and tripped.cut and safety.deadline_ns is None
    assert safety.take_status() == Status(False, True, False, False)
    # latched: an enabled command does not run, even with the limit clear again
    assert_zero(command(safety, T0 + MS), Mode.LIMIT_TRIP)
    again = safety.on_reading(T0 + MS, False)
    assert_zero(again, Mode.LIMIT_TRIP)
    assert not again.limit_latched and not again.cut  # latched already: no second trip
    # an enable-clear command whose reading still trips: still latched
    assert_zero(command(safety, T0 + 2 * MS, enable=False), Mode.LIMIT_TRIP)
    assert_zero(safety.on_reading(T0 + 2 * MS, True), Mode.LIMIT_TRIP)
    # an enable-clear command that finds it clear releases it
    command(safety, T0 + 3 * MS, enable=False)
    assert_zero(safety.on_reading(T0 + 3 * MS, False), Mode.IDLE)
    assert safety.take_status().limit_tripped is False
    assert command(safety, T0 + 4 * MS).enabled


def test_a_limit_while_the_driver_is_off_latches_without_a_cut() -> None:
    safety = Safety(CAP_MS)
    command(safety, T0, enable=False)
    tripped = safety.on_reading(T0, True)
    assert tripped.limit_latched and not tripped.cut
    assert_zero(tripped, Mode.LIMIT_TRIP)


def test_an_estop_while_the_limit_is_latched_is_the_reason_and_the_latch_stays() -> None:
    safety = Safety(CAP_MS)
    command(safety, T0)
    safety.on_reading(T0, True)
    assert_zero(command(safety, T0 + MS, estop=True, enable=False), Mode.ESTOP)
    safety.on_reading(T0 + MS, False)  # enable clear and clear: released, still e-stopped
    assert_zero(safety.on_tick(T0 + MS), Mode.ESTOP)
    assert safety.take_status() == Status(False, False, True, False)


@pytest.mark.parametrize("bad", [0, -1, True, 1.5, "100"])
def test_the_cap_must_be_a_positive_int(bad: object) -> None:
    with pytest.raises(ValueError, match="max_watchdog_ms"):
        Safety(bad)  # type: ignore[arg-type]


# --- every ordering ------------------------------------------------------------------------

COMMANDS = ("command", "estop", "release")
READINGS = ("sample", "limit")
EVENTS = ("command", "sample", "limit", "stall", "estop", "release")
"""command: enabled, 0.5 duty, 50 ms watchdog; estop: the same with the e-stop flag;
release: enable clear; sample, limit: a reading, clear or with a limit tripped; stall: the
loop wakes up after a gap with nothing received."""
GAPS_MS = (25, 60)
"""Before one event: shorter than the 50 ms watchdog, or longer (two short ones add up to
exactly 50 ms: the deadline itself)."""


@dataclass(frozen=True)
class Event:
    t: int
    kind: str


def last_command(history: Sequence[Event], end: int) -> int | None:
    """Index of the last command among history[:end]."""
    found = [k for k in range(end) if history[k].kind in COMMANDS]
    return found[-1] if found else None


def latched(history: Sequence[Event], end: int) -> bool:
    """After history[:end]: a limit reading, and no clear reading since that came while the
    last command had enable clear."""
    limits = [j for j in range(end) if history[j].kind == "limit"]
    if not limits:
        return False
    return not any(history[s].kind == "sample"
                   and (c := last_command(history, s)) is not None
                   and history[c].kind == "release" for s in range(limits[-1] + 1, end))


def deadline(history: Sequence[Event], c: int) -> int | None:
    """The watchdog deadline of command c, when it ran (enabled, no e-stop, not latched)."""
    if history[c].kind != "command" or latched(history, c):
        return None
    return history[c].t + WATCHDOG_MS * MS


def running(history: Sequence[Event], end: int) -> bool:
    """After history[:end], at the last event's time."""
    c = last_command(history, end)
    if c is None or (due := deadline(history, c)) is None:
        return False
    return (history[end - 1].t < due
            and not any(history[k].kind == "limit" for k in range(c + 1, end)))


def expected_mode(history: Sequence[Event], end: int) -> Mode:
    c = last_command(history, end)
    if running(history, end):
        return Mode.COMMANDING
    if c is not None and history[c].kind == "estop":
        return Mode.ESTOP
    if latched(history, end):
        return Mode.LIMIT_TRIP
    if c is None:
        return Mode.LISTENING
    if deadline(history, c) is not None:  # it ran, no limit cut it: the watchdog did
        return Mode.WATCHDOG_TRIP
    return Mode.IDLE


def trips_at(history: Sequence[Event], i: int) -> int | None:
    """since_ns of the watchdog trip event i reports: the first event at or after the
    deadline of the command before it, if that command was still running just before."""
    c = last_command(history, i)
    if c is None or (due := deadline(history, c)) is None or history[i].t < due:
        return None
    if any(history[k].t >= due or history[k].kind == "limit" for k in range(c + 1, i)):
        return None  # noticed earlier, or a limit cut the driver first
    return history[i].t - history[c].t


def apply(safety: Safety, event: Event) -> Verdict:
    if event.kind == "command":
        return command(safety, event.t)
    if event.kind == "estop":
        return command(safety, event.t, estop=True)
    if event.kind == "release":
        return command(safety, event.t, duty=0.3, enable=False)
    if event.kind in READINGS:
        return safety.on_reading(event.t, event.kind == "limit")
    return safety.on_tick(event.t)


def check_sequence(history: Sequence[Event]) -> None:
    safety = Safety(CAP_MS)
    reported_since = -1  # index of the last status taken
    for i, event in enumerate(history):
        verdict = apply(safety, event)
        end = i + 1
        on = running(history, end)
        where = f"after {[(e.kind, (e.t - T0) // MS) for e in history[:end]]}"
        assert (verdict.enabled, verdict.duty) == (on, DUTY if on else 0.0), where
        assert verdict.mode is expected_mode(history, end), where
        since = trips_at(history, i)
        got = verdict.watchdog_trip
        assert (None if got is None else got.since_ns) == since, where
        cut = event.kind not in COMMANDS and (
            since is not None or (event.kind == "limit" and running(history, i)))
        assert verdict.cut is cut, where
        assert verdict.limit_latched is (event.kind == "limit" and not latched(history, i)), where
        c = last_command(history, end)
        due = None if c is None or not on else deadline(history, c)
        assert safety.deadline_ns == due, where
        if event.kind in READINGS:  # the loop answers a reading with a sample: its flags
            tripped = any(trips_at(history, k) is not None
                          for k in range(reported_since + 1, end))
            reported_since = i
            assert safety.take_status() == Status(
                watchdog_tripped=tripped, limit_tripped=latched(history, end),
                estopped=c is not None and history[c].kind == "estop",
                driver_enabled=on), where


def sequences() -> list[list[Event]]:
    """Every order of EVENTS, with every choice of GAPS_MS before each event."""
    out = []
    for order in itertools.permutations(EVENTS):
        for gaps in itertools.product(GAPS_MS, repeat=len(order)):
            times = itertools.accumulate(gap * MS for gap in gaps)
            out.append([Event(T0 + dt, kind) for dt, kind in zip(times, order, strict=True)])
    return out


@pytest.mark.slow
def test_every_ordering_of_the_events_with_gaps_before_and_after_the_watchdog() -> None:
    """720 orders × 64 gap patterns: 46 080 sequences of six events."""
    all_sequences = sequences()
    assert len(all_sequences) == 720 * 64
    for history in all_sequences:
        check_sequence(history)


def test_the_reference_sees_what_matters() -> None:
    """The reference is not vacuous: the orders cover a run, each reason, a trip, a cut."""
    seen_modes: set[Mode] = set()
    trips = cuts = 0
    for history in sequences():
        for end in range(1, len(history) + 1):
            seen_modes.add(expected_mode(history, end))
            trips += trips_at(history, end - 1) is not None
            cuts += history[end - 1].kind == "limit" and running(history, end - 1)
    assert seen_modes == set(Mode)
    assert trips > 0 and cuts > 0
