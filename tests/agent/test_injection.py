"""The fault injection's timing and dice (agent/injection.py: DelayLine, Injector) on a fake clock.

The options' validation is tested through the CLI (test_agent.py); the loop applying them by
real agents on loopback (test_agent.py: drop, delay, stall).
"""

from __future__ import annotations

from agent.faults import Faults
from agent.injection import DelayLine, Injector

MS = 1_000_000  # ns
T0 = 5_000 * MS


def test_each_datagram_is_due_its_delay_after_it_was_put_in_one_queue() -> None:
    line: DelayLine[int] = DelayLine(20 * MS)
    assert line.next_due is None and line.take_due(T0) == []
    for k in range(20):  # one every 5 ms, as a 200 Hz server would send
        line.put(T0 + 5 * k * MS, k)
    assert len(line) == 20 and line.next_due == T0 + 20 * MS
    assert line.take_due(T0 + 20 * MS - 1) == []  # 1 ns early: nothing
    out: list[int] = []
    for k in range(20):  # each leaves at its own time + 20 ms, not 20 ms after the one before
        due = T0 + (5 * k + 20) * MS
        assert line.next_due == due
        assert line.take_due(due - 1) == []
        got = line.take_due(due)
        assert got == [k]
        out += got
    assert out == list(range(20)) and len(line) == 0


def test_a_late_look_takes_every_due_datagram_in_order() -> None:
    line: DelayLine[str] = DelayLine(20 * MS)
    for k, item in enumerate("abcd"):
        line.put(T0 + k * MS, item)
    line.put(T0 + 3 * MS, "e")  # the same time as "d": after it
    assert line.take_due(T0 + 1_000 * MS) == ["a", "b", "c", "d", "e"]


def test_no_delay_means_due_at_once() -> None:
    line: DelayLine[str] = DelayLine(0)
    line.put(T0, "x")
    assert line.take_due(T0) == ["x"]


def test_the_first_command_schedules_the_one_stall() -> None:
    inject = Injector(Faults(stall_after_s=0.2, stall_ms=100.0))
    assert inject.stall_ns == 100 * MS
    assert inject.stall_at is None and not inject.stall_due(T0 + 10_000 * MS)  # no command yet
    inject.on_command(T0)
    inject.on_command(T0 + 100 * MS)  # later commands do not move it
    assert inject.stall_at == T0 + 200 * MS
    assert not inject.stall_due(T0 + 200 * MS - 1)
    assert inject.stall_due(T0 + 250 * MS)  # the first look at or after its time
    assert inject.stall_at is None and not inject.stall_due(T0 + 300 * MS)  # once only
    inject.on_command(T0 + 400 * MS)
    assert inject.stall_at is None


def test_without_a_stall_nothing_is_scheduled() -> None:
    inject = Injector(Faults())
    inject.on_command(T0)
    assert inject.stall_at is None and not inject.stall_due(T0 + 10**12)
    assert inject.delay_ns == 0


def test_drops_are_drawn_from_the_seed_independently_each_way() -> None:
    def draws(seed: int) -> tuple[list[bool], list[bool]]:
        inject = Injector(Faults(drop=0.5, seed=seed))
        return ([inject.drop_in() for _ in range(400)], [inject.drop_out() for _ in range(400)])

    drops_in, drops_out = draws(7)
    assert (drops_in, drops_out) == draws(7)  # reproducible
    assert draws(8) != (drops_in, drops_out)
    assert drops_in != drops_out  # two generators, not one
    assert 140 < sum(drops_in) < 260 and 140 < sum(drops_out) < 260  # about half (seeded)
    never = Injector(Faults(seed=7))
    assert not any(never.drop_in() or never.drop_out() for _ in range(400))
