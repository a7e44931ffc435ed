"""Link health on a fake clock: hand-computed windows, edges, fill, wrap, bursts, delays."""

from __future__ import annotations

import heapq
from collections.abc import Callable

import pytest

from server.linkhealth import MIN_JUDGED, SEQ_MODULUS, LinkHealth
from sim.errors import ParameterError

MS = 1e-3


def health(window_s: float = 1.0, grace_s: float = 0.02, max_loss: float = 0.2,
           max_rtt_s: float = 0.02) -> LinkHealth:
    return LinkHealth(window_s=window_s, grace_s=grace_s, max_loss_fraction=max_loss,
                      max_rtt_s=max_rtt_s)


def drive(h: LinkHealth, n: int, rtt_of: Callable[[int], float | None], *,
          period_s: float = MS, first_seq: int = 0, first_i: int = 0,
          until_s: float | None = None) -> float:
    """Commands i = first_i … first_i + n − 1 sent at i·period_s with seq first_seq + i − first_i
    (mod 2^32); the answer to command i (rtt_of(i) [s], None: lost) is fed when it arrives,
    before any command sent at or after that time; those after the last send come at the
    end, up to until_s (None: all of them). Returns the last send time."""
    arrivals: list[tuple[float, int, float]] = []
    t = 0.0
    for i in range(first_i, first_i + n):
        t = i * period_s
        while arrivals and arrivals[0][0] <= t:
            _, seq, rtt = heapq.heappop(arrivals)
            h.answered(seq, rtt)
        seq = (first_seq + i - first_i) % SEQ_MODULUS
        h.sent(seq, t)
        rtt = rtt_of(i)
        if rtt is not None:
            heapq.heappush(arrivals, (t + rtt, seq, rtt))
    for at, seq, rtt in sorted(arrivals):
        if until_s is None or at <= until_s:
            h.answered(seq, rtt)
    return t


def test_a_good_link_has_no_loss_and_its_round_trip() -> None:
    h = health()
    drive(h, 2000, lambda i: 0.3 * MS)
    f = h.figures(1.9995)
    # window (0.9995, 1.9995]: commands 1000 … 1999; judged up to 1.9795: 1000 … 1979
    assert (f.commands, f.judged, f.lost, f.answered) == (1000, 980, 0, 1000)
    assert f.loss_fraction == 0.0 and f.filled
    assert f.rtt_p50_s == f.rtt_p99_s == f.rtt_max_s == pytest.approx(0.3 * MS)
    assert f.delay_s == f.rtt_p50_s
    assert h.verdict(1.9995) is None


def test_the_quantiles_are_nearest_rank() -> None:
    h = health(window_s=10.0, grace_s=0.5)
    # 100 commands 10 ms apart with round trips 1, 2, …, 100 ms
    drive(h, 100, lambda i: (i + 1) * MS, period_s=0.01)
    f = h.figures(1.2)
    assert f.answered == 100
    assert f.rtt_p50_s == pytest.approx(50 * MS)  # rank ⌈0.5·100⌉ = 50
    assert f.rtt_p99_s == pytest.approx(99 * MS)  # rank 99
    assert f.rtt_max_s == pytest.approx(100 * MS)


def test_loss_exactly_at_the_limit_does_not_trip_and_above_it_does() -> None:
    every_5th = health()
    drive(every_5th, 1501, lambda i: None if i % 5 == 0 else 0.2 * MS)
    f = every_5th.figures(1.5005)
    # window (0.5005, 1.5005]: 501 … 1500; judged to 1.4805: 501 … 1480 (980), of which
    # 505, 510, …, 1480 lost: 196 = 20 % exactly, not above the limit
    assert (f.commands, f.judged, f.lost) == (1000, 980, 196)
    assert f.loss_fraction == pytest.approx(0.2)
    assert every_5th.verdict(1.5005) is None
    every_4th = health()
    drive(every_4th, 1501, lambda i: None if i % 4 == 0 else 0.2 * MS)
    trip = every_4th.verdict(1.5005)
    assert trip is not None and trip.limit == "link_loss"
    assert trip.figures.lost == 245  # 504, 508, …, 1480
    assert trip.reason == ("link loss 25 % (245 of 980 commands unanswered over the last 1 s) "
                           "exceeds link.max_loss_fraction = 20 %")


def test_the_window_edges() -> None:
    # binary fractions: no rounding at the edges
    h = health(window_s=1.0, grace_s=0.25)
    h.sent(1, 0.5)
    assert h.figures(0.74).judged == 0 and h.figures(0.74).commands == 1  # younger than grace
    assert h.figures(0.75).judged == 1 and h.figures(0.75).lost == 1  # sent at now − grace
    assert h.figures(1.25).lost == 1
    f = h.figures(1.5)  # sent at now − window: out
    assert (f.commands, f.judged, f.lost, f.loss_fraction) == (0, 0, 0, None)
    h.answered(1, 0.1)  # too late: forgotten, ignored
    assert h.figures(1.5).answered == 0


def test_no_verdict_before_the_window_has_filled_enough() -> None:
    h = health()
    drive(h, 500, lambda i: None)  # nothing ever answered
    assert h.verdict(0.4995) is None  # first command 0.4995 s ago: less than half the window
    drive(h, 1, lambda i: None, first_seq=500, first_i=500)
    trip = h.verdict(0.5005)
    assert trip is not None and trip.limit == "link_loss"
    assert trip.figures.loss_fraction == 1.0 and trip.figures.rtt_p50_s is None
    # a slow command rate: half a window passed, but fewer than MIN_JUDGED judged
    slow = health(grace_s=0.04)
    drive(slow, 6, lambda i: None, period_s=0.1)  # 0.0, 0.1, …, 0.5
    assert slow.figures(0.55).judged == 6 < MIN_JUDGED
    assert slow.verdict(0.55) is None
    drive(slow, 4, lambda i: None, period_s=0.1, first_seq=6, first_i=6)  # … 0.9
    assert slow.figures(0.95).judged == MIN_JUDGED
    assert slow.verdict(0.95) is not None


def test_a_late_answer_is_no_longer_lost_and_a_repeat_is_ignored() -> None:
    h = health(window_s=1.0, grace_s=0.25)
    h.sent(7, 0.0)
    h.sent(8, 0.125)
    assert h.figures(0.375).lost == 2
    h.answered(8, 0.3)  # after grace: still counts
    assert h.figures(0.375).lost == 1 and h.figures(0.375).answered == 1
    h.answered(8, 0.01)  # a repeat keeps the first
    h.answered(99, 0.01)  # never sent
    f = h.figures(0.375)
    assert (f.lost, f.answered, f.rtt_max_s) == (1, 1, 0.3)


def test_sequence_numbers_wrap() -> None:
    h = health()
    start = SEQ_MODULUS - 300
    drive(h, 1000, lambda i: 0.5 * MS, first_seq=start)
    f = h.figures(0.9995)
    assert (f.commands, f.lost, f.answered) == (1000, 0, 1000)
    h.sent(700, 1.0)  # 2^32 − 300 + 1000 − 2^32
    h.answered(SEQ_MODULUS + 700, 0.4 * MS)  # taken modulo 2^32
    assert h.figures(1.0).answered == 1000  # 1000 in (0, 1]: command 0 (at 0.0) is out
    with pytest.raises(ParameterError, match="seq"):
        h.sent(SEQ_MODULUS, 1.0)
    with pytest.raises(ParameterError, match="now_s: must not go back in time"):
        h.figures(0.5)


def test_a_burst_of_loss() -> None:
    short = health()  # 150 ms without an answer: 15 % of the window
    drive(short, 2201, lambda i: None if 2000 <= i < 2150 else 0.2 * MS)
    f = short.figures(2.2005)
    assert (f.judged, f.lost) == (980, 150)
    assert short.verdict(2.2005) is None
    long = health()  # 300 ms: at 2.3005, 2000 … 2280 of the judged 1301 … 2280 are lost
    drive(long, 2301, lambda i: None if 2000 <= i < 2300 else 0.2 * MS)
    trip = long.verdict(2.3005)
    assert trip is not None and trip.limit == "link_loss"
    assert (trip.figures.judged, trip.figures.lost) == (980, 281)
    assert trip.reason.startswith("link loss 28.7 % (281 of 980")
    # the machine only judges: once the burst has left the window it says nothing
    drive(long, 1300, lambda i: 0.2 * MS, first_seq=2301, first_i=2301)
    assert long.verdict(3.6005) is None


def test_a_steady_delay_beyond_the_rig_files_limit_trips() -> None:
    h = health()
    drive(h, 501, lambda i: 30 * MS, until_s=0.5)  # 0.0 … 0.5
    f = h.figures(0.5)
    assert f.rtt_p50_s == pytest.approx(30 * MS)
    # answers 30 ms late: the judged commands of the last 10 ms (0.471 … 0.480) are not
    # answered yet; the judged ones are 0.000 … 0.480
    assert (f.judged, f.lost) == (481, 10) and f.loss_fraction == pytest.approx(10 / 481)
    trip = h.verdict(0.5)
    assert trip is not None and trip.limit == "link_delay"
    assert trip.reason == ("link round trip 30 ms (median over the last 1 s) exceeds "
                           "link.max_rtt_ms = 20")
    early = health()
    drive(early, 500, lambda i: 30 * MS, until_s=0.4995)
    assert early.verdict(0.4995) is None  # not before half the window


def test_the_gates_delay_limit() -> None:
    h = health()
    h.set_delay_limit(6 * MS, "stable up to 6 periods")
    drive(h, 1000, lambda i: 5.9 * MS)
    assert h.verdict(0.999) is None
    later = health()
    later.set_delay_limit(6 * MS, "stable up to 6 periods")
    drive(later, 1000, lambda i: 6 * MS)
    trip = later.verdict(0.999)
    assert trip is not None and trip.limit == "link_delay"
    assert trip.reason == ("link round trip 6 ms (median over the last 1 s) reaches 6 ms, "
                           "where the test's gains lose stability: stable up to 6 periods")
    later.set_delay_limit(None)  # e.g. gains without feedback
    assert later.verdict(0.999) is None


def test_a_stall_moves_the_median_little_and_trips_nothing() -> None:
    """The rig stalls 40 ms: the answers to 1000 … 1039 come at once at 1.0403 s (round trips
    40.3 … 0.3 ms); the median stays at 0.3 ms, p99 shows the stall."""
    h = health()

    def rtt(i: int) -> float:
        return 1.0403 - i * MS if 1000 <= i < 1040 else 0.3 * MS

    drive(h, 1500, rtt)
    f = h.figures(1.4995)
    assert f.rtt_p50_s == pytest.approx(0.3 * MS)
    assert f.rtt_p99_s is not None and f.rtt_p99_s > 20 * MS
    assert f.lost == 0
    assert h.verdict(1.4995) is None


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"window_s": 0.0}, "window_s"), ({"grace_s": 1.0}, "grace_s"),
    ({"grace_s": -0.1}, "grace_s"), ({"max_loss": 0.0}, "max_loss_fraction"),
    ({"max_loss": 1.1}, "max_loss_fraction"), ({"max_rtt_s": 0.0}, "max_rtt_s")])
def test_bad_arguments_name_the_field(kwargs: dict[str, float], field: str) -> None:
    with pytest.raises(ParameterError, match=f"^{field}: "):
        health(**kwargs)
