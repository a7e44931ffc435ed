"""The server's link watchdog (server.linkwatchdog), and with the e-stop latch
(server.estoplatch) as the loop and server.netrun use them: every transition and every
ordering of sample, stale tick, gap, e-stop and end, on a fake clock."""

from __future__ import annotations

import itertools

import pytest

from server.estoplatch import EstopLatch
from server.linkwatchdog import LinkVerdict, LinkWatchdog, SampleFlags

T = 1e-3  # the control period [s]
TIMEOUT_S = 5e-3
OK = SampleFlags()


def test_samples_are_fresh_and_ticks_without_one_stale_until_the_timeout() -> None:
    dog = LinkWatchdog(TIMEOUT_S)
    assert dog.tick(0.0, OK) is LinkVerdict.FRESH
    dog.sent(0.0)
    for k in range(1, 6):  # 1 … 5 ms after the command: not yet more than the timeout
        assert dog.tick(k * T, None) is LinkVerdict.STALE
        dog.sent(k * T)  # later commands do not move the wait's start
    assert dog.silent_for_s(5 * T) == pytest.approx(5 * T)
    assert dog.tick(5.001e-3, None) is LinkVerdict.SILENT
    assert dog.verdict is LinkVerdict.SILENT and dog.ended
    assert dog.tick(6 * T, OK) is LinkVerdict.ENDED  # a late sample undoes nothing


def test_a_sample_closes_the_wait_and_the_next_command_opens_a_new_one() -> None:
    dog = LinkWatchdog(TIMEOUT_S)
    dog.sent(0.0)
    assert dog.tick(4 * T, None) is LinkVerdict.STALE
    assert dog.tick(4.5e-3, OK) is LinkVerdict.FRESH
    assert dog.waiting_since_s is None and dog.silent_for_s(1.0) == 0.0
    assert dog.tick(100.0, None) is LinkVerdict.STALE  # nothing sent: no wait, no blame
    dog.sent(100.0)
    assert dog.tick(100.0 + 4.9e-3, None) is LinkVerdict.STALE
    assert dog.tick(100.0 + 5.1e-3, None) is LinkVerdict.SILENT


def test_a_server_that_was_late_itself_does_not_blame_the_rig() -> None:
    dog = LinkWatchdog(TIMEOUT_S)
    dog.tick(0.0, OK)
    # the server stalled 50 ms without sending: the first command after it opens the wait
    dog.sent(0.050)
    assert dog.tick(0.051, None) is LinkVerdict.STALE


@pytest.mark.parametrize(("flags", "verdict"), [
    (SampleFlags(watchdog_tripped=True), LinkVerdict.AGENT_WATCHDOG),
    (SampleFlags(limit_tripped=True), LinkVerdict.RIG_LIMIT),
    (SampleFlags(estopped=True), LinkVerdict.RIG_ESTOP),
    (SampleFlags(watchdog_tripped=True, limit_tripped=True, estopped=True),
     LinkVerdict.AGENT_WATCHDOG),
    (SampleFlags(limit_tripped=True, estopped=True), LinkVerdict.RIG_LIMIT),
])
def test_the_agents_flags_end_the_run(flags: SampleFlags, verdict: LinkVerdict) -> None:
    dog = LinkWatchdog(TIMEOUT_S)
    dog.sent(0.0)
    assert dog.tick(T, flags) is verdict and verdict.terminal
    assert dog.verdict is verdict
    assert dog.tick(2 * T, OK) is LinkVerdict.ENDED


def test_the_rigs_e_stop_echoing_the_servers_is_not_the_rigs() -> None:
    dog = LinkWatchdog(TIMEOUT_S)
    dog.sent(0.0, estop=True)
    assert dog.tick(T, SampleFlags(estopped=True)) is LinkVerdict.FRESH


def test_end_and_bad_timeouts() -> None:
    dog = LinkWatchdog(TIMEOUT_S)
    dog.end()
    assert dog.tick(0.0, OK) is LinkVerdict.ENDED and dog.verdict is None
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="positive"):
            LinkWatchdog(bad)
    assert not LinkVerdict.FRESH.terminal and not LinkVerdict.STALE.terminal


class Run:
    """A network run as the loop and server.netrun drive the two machines, one tick per
    event: the e-stop latch at the tick's start, then the watchdog, then the command."""

    def __init__(self) -> None:
        self.now = 0.0
        self.latch = EstopLatch(0.0)
        self.dog = LinkWatchdog(TIMEOUT_S)
        self.presses = 0.0
        self.outcome: str | None = None
        self.commands: list[tuple[float, bool]] = []  # (duty, e-stop bit) of each command
        self.dog.sent(self.now)

    def tick(self, flags: SampleFlags | None) -> None:
        if self.outcome is not None:
            return  # the run is over: no tick, no command
        self.now += T
        estop = self.latch.check(self.presses, self.now, self.now) is not None
        verdict = self.dog.tick(self.now, flags)
        if verdict is LinkVerdict.SILENT:
            self.outcome = "silent"
            self.commands.append((0.0, True))  # the agent is sent an e-stop
            return
        self.commands.append((0.0 if estop else 0.3, estop))  # this tick's actuator
        self.dog.sent(self.now, estop)
        if estop:
            self.outcome = "estopped"

    def event(self, name: str) -> None:
        if name == "sample":
            self.tick(OK)
        elif name == "stale":  # a tick with no new sample (an old one is dropped before)
            self.tick(None)
        elif name == "gap":  # 10 ms with nothing from the rig, then a tick
            self.now += 10e-3
            self.tick(None)
        elif name == "estop":
            self.presses += 1.0
            self.tick(OK)
        elif name == "end" and self.outcome is None:
            self.latch.end()
            self.dog.end()
            self.outcome = "ended"


@pytest.mark.parametrize("order", list(itertools.permutations(
    ["sample", "stale", "gap", "estop", "end"])))
def test_every_ordering_ends_once_with_the_first_ending_event(order: tuple[str, ...]) -> None:
    run = Run()
    for name in order:
        run.event(name)
    first = next(name for name in order if name in ("gap", "estop", "end"))
    assert run.outcome == {"gap": "silent", "estop": "estopped", "end": "ended"}[first]
    if first != "end":  # the run's last command zeroes the actuator, with the e-stop bit
        assert run.commands[-1] == (0.0, True)
    zeroed = [i for i, (_, estop) in enumerate(run.commands) if estop]
    assert all(duty == 0.0 for duty, _ in run.commands[zeroed[0]:]) if zeroed else True
    cut = order.index(first)
    ticks_before = sum(name in ("sample", "stale") for name in order[:cut])
    assert len(run.commands) == ticks_before + (first != "end")
