"""The e-stop latch (server.estoplatch): every transition, on a fake clock."""

from __future__ import annotations

import pytest

from server.estoplatch import EstopLatch, LatchState, Press


def test_no_press_never_latches() -> None:
    latch = EstopLatch(3.0)
    for k in range(100):
        assert latch.check(3.0, 0.5, k * 1e-3) is None
    assert latch.state is LatchState.ARMED and not latch.latched


def test_a_press_before_the_run_was_asked_does_not_stop_it() -> None:
    latch = EstopLatch(5.0)  # five presses before: the counter the run saw
    assert latch.check(5.0, 0.1, 1.0) is None


def test_the_first_tick_after_a_press_acts_on_it_once_with_its_latency() -> None:
    latch = EstopLatch(0.0)
    assert latch.check(0.0, 0.0, 1.000) is None
    press = latch.check(1.0, 1.0004, 1.001)  # pressed 0.4 ms before tick 1 started
    assert press == Press(1.0, 1.0004, 1.001)
    assert press.latency_s == pytest.approx(0.6e-3)
    assert latch.state is LatchState.LATCHED and latch.latched
    assert latch.check(2.0, 1.0015, 1.002) is None  # a second press: the run is stopping
    assert latch.press is press


def test_presses_between_two_ticks_are_one_e_stop_with_the_last_press_time() -> None:
    latch = EstopLatch(0.0)
    press = latch.check(3.0, 2.5, 2.6)  # three presses, the last at 2.5 s
    assert press is not None and press.seq == 3.0 and press.pressed_at_s == 2.5


def test_a_press_stamped_after_the_tick_read_it_counts_zero_latency() -> None:
    press = EstopLatch(0.0).check(1.0, 2.0001, 2.0)
    assert press is not None and press.latency_s == 0.0


@pytest.mark.parametrize("after_latch", [False, True])
def test_after_the_end_nothing_latches(after_latch: bool) -> None:
    latch = EstopLatch(0.0)
    if after_latch:
        assert latch.check(1.0, 0.0, 0.001) is not None
    latch.end()
    assert latch.state is LatchState.ENDED
    assert latch.check(7.0, 1.0, 1.001) is None
    assert latch.latched is after_latch  # how the run ended is kept
