"""The stream's message limit on a fake clock: bursts, the steady rate, ignoring, closing."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.ratelimit import MessageLimit, Verdict

A, X, C = Verdict.ACCEPT, Verdict.IGNORE, Verdict.CLOSE


def test_a_burst_is_accepted_then_the_excess_ignored_then_the_flood_closed() -> None:
    limit = MessageLimit(rate_per_s=10.0, burst=4)
    verdicts = [limit.message(0.0) for _ in range(10)]
    # 4 tokens; 4 ignored fill the excess to 4 (= burst, not above); the 9th closes
    assert verdicts == [A, A, A, A, X, X, X, X, C, C]
    assert limit.ignored == 5
    assert limit.closed
    assert limit.message(100.0) is C  # closed for good, however long it waits


def test_the_steady_rate_is_accepted_for_ever() -> None:
    limit = MessageLimit(rate_per_s=20.0, burst=1)
    assert all(limit.message(k * 0.05) is A for k in range(10_000))  # exactly 20 a second
    assert limit.ignored == 0


def test_tokens_come_back_at_the_rate_up_to_the_burst() -> None:
    limit = MessageLimit(rate_per_s=2.0, burst=3)
    assert [limit.message(0.0) for _ in range(3)] == [A, A, A]
    assert limit.message(0.0) is X
    assert limit.message(0.25) is X  # half a token
    assert limit.message(0.5) is A  # one token after 0.5 s
    assert [limit.message(100.0) for _ in range(4)] == [A, A, A, X]  # never more than burst


def test_between_the_rate_and_twice_the_rate_messages_are_ignored_never_closed() -> None:
    limit = MessageLimit(rate_per_s=10.0, burst=5)
    verdicts = [limit.message(k / 19.0) for k in range(19 * 60)]  # 19 a second for a minute
    assert C not in verdicts
    accepted = verdicts.count(A)
    assert 10 * 60 <= accepted <= 10 * 60 + 5 + 1  # the rate, plus the first burst
    assert limit.ignored == len(verdicts) - accepted


def test_above_twice_the_rate_the_client_is_closed() -> None:
    limit = MessageLimit(rate_per_s=10.0, burst=5)
    verdicts = [limit.message(k / 25.0) for k in range(25 * 60)]  # 25 a second
    assert C in verdicts
    # the excess grows at 25 - 2·10 = 5 a second: above 5 after the burst, 1 s of ignoring
    # and about a second more
    first_close = verdicts.index(C) / 25.0
    assert 1.0 <= first_close <= 3.0


def test_a_clock_that_goes_back_counts_as_no_time() -> None:
    limit = MessageLimit(rate_per_s=1.0, burst=2)
    assert limit.message(10.0) is A
    assert limit.message(10.0) is A
    assert limit.message(5.0) is X  # no refill from going back
    assert limit.message(10.5) is X  # only half a second since 10.0
    assert limit.message(11.0) is A


@pytest.mark.parametrize(("rate", "burst"), [(0.0, 1), (-1.0, 1), (float("nan"), 1),
                                             (float("inf"), 1), (1.0, 0)])
def test_bad_limits_are_refused(rate: float, burst: int) -> None:
    with pytest.raises(ValueError, match=r"rate_per_s|burst"):
        MessageLimit(rate, burst)


@settings(max_examples=200, deadline=None)
@given(rate=st.floats(0.5, 100.0), burst=st.integers(1, 50),
       gaps=st.lists(st.floats(0.0, 0.5), min_size=1, max_size=400))
def test_accepted_messages_never_exceed_burst_plus_rate_times_the_window(
        rate: float, burst: int, gaps: list[float]) -> None:
    limit = MessageLimit(rate, burst)
    accepted, t = [], 0.0
    for gap in gaps:
        t += gap
        if limit.message(t) is A:
            accepted.append(t)
    for i, start in enumerate(accepted):
        for j in range(i, len(accepted)):
            window = accepted[j] - start
            assert j - i + 1 <= burst + rate * window + 1e-6
