"""Link health: a network rig's round trips and loss over a sliding window, and its trips.

A pure state machine: time is an argument, nothing here reads a clock or a socket. The run
on a network rig (server.netrun) feeds it once per tick and asks for a verdict:

    health = LinkHealth(window_s=1.0, grace_s=0.02, max_loss_fraction=0.2, max_rtt_s=0.02)
    health.sent(seq, now_s)                    # command seq left at now_s [s]
    health.answered(seq, rtt_s)                # a sample named command seq; its round trip
    health.set_delay_limit(limit_s, text)      # round trips below limit_s keep the gains stable
    trip = health.verdict(now_s)               # None, or a LinkTrip (limit name, reason)
    f = health.figures(now_s)                  # the windowed figures (LinkFigures)

The window holds the commands sent in (now − window_s, now]. Of those, the commands sent at
or before now − grace_s are judged (a younger one may still be answered in time):

    loss = lost / judged,   lost = judged commands without an answer so far

An answer that comes after grace_s still counts: the command is no longer lost. A sample
that came after a newer one was never used by the loop; the link drops it as old and does not
report it, so its command counts as lost (docs/rig-protocol.md §Loss and reordering). Round
trips are those of the answered commands in the window: p50, p99 and max, nearest rank
(the value of rank ⌈q·n⌉ among n sorted). The link's delay is the windowed median round trip
(p50): the delay most ticks see. One late answer, or a burst of them after a stall, moves it
little; a steady delay moves it within half a window; what never comes is loss.

Sequence numbers are the link's, modulo 2^32 (0 follows 4294967295): a command is found by
its number, so the wrap needs nothing special as long as no number repeats within a window.
An answer to a command not in the window (too old, never sent, or a repeat) is ignored.

Verdict: None until the window has filled enough (the first command was sent at least
window_s·MIN_FILL ago and at least MIN_JUDGED commands are judged), then the first of:
 1. delay = windowed p50 > max_rtt_s                 → "link_delay" (the rig file's limit)
 2. delay ≥ the gate's limit (set_delay_limit)       → "link_delay" (the gains' delay margin)
 3. loss > max_loss_fraction                         → "link_loss"
The reason names the measured figure, the limit and where the limit comes from.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from sim import validate
from sim.errors import ParameterError

MIN_FILL = 0.5
"""The window must span at least this fraction of window_s before a verdict."""
MIN_JUDGED = 10
"""At least this many judged commands before a verdict (a verdict on a handful is noise)."""
SEQ_MODULUS = 2**32


@dataclass(frozen=True)
class LinkFigures:
    """The window's figures at one time: commands sent in it, judged, lost, loss (None
    before any is judged), round trips of its answered commands [s] (None before any)."""

    window_s: float
    commands: int
    judged: int
    lost: int
    answered: int
    loss_fraction: float | None
    rtt_p50_s: float | None
    rtt_p99_s: float | None
    rtt_max_s: float | None
    filled: bool

    @property
    def delay_s(self) -> float | None:
        """The link's delay: the windowed median round trip (module docstring)."""
        return self.rtt_p50_s


@dataclass(frozen=True)
class LinkTrip:
    """A trip: limit "link_delay" or "link_loss", the reason in words, the figures."""

    limit: str
    reason: str
    figures: LinkFigures


class _Command:
    __slots__ = ("judged", "rtt_s", "sent_s", "seq")

    def __init__(self, seq: int, sent_s: float) -> None:
        self.seq = seq
        self.sent_s = sent_s
        self.rtt_s: float | None = None
        self.judged = False


def _rank(values: list[float], q: float) -> float:
    """Nearest rank: the ⌈q·n⌉-th smallest of the sorted values (q in (0, 1])."""
    return values[max(1, math.ceil(q * len(values))) - 1]


def _percent(x: float) -> str:
    return f"{x * 100:.3g} %"


class LinkHealth:
    """Round trips and loss over a sliding window, and the verdict (module docstring)."""

    def __init__(self, *, window_s: float, grace_s: float, max_loss_fraction: float,
                 max_rtt_s: float) -> None:
        self.window_s = validate.number("window_s", window_s, 0.0, 3600.0, lo_open=True)
        self.grace_s = validate.number("grace_s", grace_s, 0.0, self.window_s, hi_open=True)
        self.max_loss_fraction = validate.number("max_loss_fraction", max_loss_fraction,
                                                 0.0, 1.0, lo_open=True)
        self.max_rtt_s = validate.number("max_rtt_s", max_rtt_s, 0.0, 3600.0, lo_open=True)
        self.delay_limit_s: float | None = None
        self.delay_limit_text = ""
        self._young: deque[_Command] = deque()  # sent within grace_s: not judged yet
        self._judged: deque[_Command] = deque()  # in the window, older than grace_s
        self._by_seq: dict[int, _Command] = {}
        self._lost = 0
        self._first_s: float | None = None
        self._now_s = -math.inf

    # -- feeding --------------------------------------------------------------------------

    def sent(self, seq: int, now_s: float) -> None:
        """Command seq (0 … 2^32 − 1) left at now_s [s]. Every now_s (here, figures,
        verdict) must be at or after the one before (ParameterError otherwise)."""
        seq = validate.integer("seq", seq, 0, SEQ_MODULUS - 1)
        self._advance(now_s)
        command = _Command(seq, now_s)
        old = self._by_seq.get(seq)
        if old is not None:  # a number reused within the window: the old one is unfindable
            old.seq = -1
        self._by_seq[seq] = command
        self._young.append(command)
        if self._first_s is None:
            self._first_s = now_s

    def answered(self, seq: int, rtt_s: float) -> None:
        """A sample named command seq, rtt_s [s] after it left; ignored for a command not in
        the window or answered already."""
        command = self._by_seq.get(seq % SEQ_MODULUS)
        if command is None or command.rtt_s is not None:
            return
        command.rtt_s = max(0.0, float(rtt_s))
        if command.judged:
            self._lost -= 1

    def set_delay_limit(self, limit_s: float | None, text: str = "") -> None:
        """Round trips from limit_s [s] on make the loop unstable (sim.gate.delay_margin);
        text says so in a trip's reason. None: no such limit (a test without gains)."""
        self.delay_limit_s = limit_s
        self.delay_limit_text = text

    # -- the window -----------------------------------------------------------------------

    def _advance(self, now_s: float) -> None:
        """Judge the commands older than grace_s; forget those older than the window."""
        if not now_s >= self._now_s:
            raise ParameterError("now_s", f"must not go back in time: {now_s!r} after "
                                 f"{self._now_s!r}")
        self._now_s = now_s
        judge_to = now_s - self.grace_s
        while self._young and self._young[0].sent_s <= judge_to:
            command = self._young.popleft()
            command.judged = True
            self._lost += command.rtt_s is None
            self._judged.append(command)
        forget_to = now_s - self.window_s
        while self._judged and self._judged[0].sent_s <= forget_to:
            command = self._judged.popleft()
            self._lost -= command.rtt_s is None
            if self._by_seq.get(command.seq) is command:
                del self._by_seq[command.seq]

    def figures(self, now_s: float) -> LinkFigures:
        """The window's figures at now_s (module docstring)."""
        self._advance(now_s)
        judged = len(self._judged)
        rtts = sorted(c.rtt_s for q in (self._judged, self._young) for c in q
                      if c.rtt_s is not None)
        filled = (self._first_s is not None and judged >= MIN_JUDGED
                  and now_s - self._first_s >= MIN_FILL * self.window_s)
        return LinkFigures(
            window_s=self.window_s, commands=judged + len(self._young), judged=judged,
            lost=self._lost, answered=len(rtts),
            loss_fraction=self._lost / judged if judged else None,
            rtt_p50_s=_rank(rtts, 0.5) if rtts else None,
            rtt_p99_s=_rank(rtts, 0.99) if rtts else None,
            rtt_max_s=rtts[-1] if rtts else None, filled=filled)

    def verdict(self, now_s: float) -> LinkTrip | None:
        """None, or the trip the window calls for at now_s (module docstring)."""
        f = self.figures(now_s)
        if not f.filled:
            return None
        over = f"over the last {self.window_s:g} s"
        delay = f.delay_s
        if delay is not None and delay > self.max_rtt_s:
            return LinkTrip("link_delay", f"link round trip {delay * 1e3:.3g} ms (median "
                            f"{over}) exceeds link.max_rtt_ms = {self.max_rtt_s * 1e3:g}", f)
        limit = self.delay_limit_s
        if delay is not None and limit is not None and delay >= limit:
            return LinkTrip("link_delay", f"link round trip {delay * 1e3:.3g} ms (median "
                            f"{over}) reaches {limit * 1e3:.3g} ms, where the test's gains "
                            f"lose stability: {self.delay_limit_text}", f)
        loss = f.loss_fraction
        if loss is not None and loss > self.max_loss_fraction:
            return LinkTrip("link_loss", f"link loss {_percent(loss)} ({f.lost} of {f.judged} "
                            f"commands unanswered {over}) exceeds link.max_loss_fraction = "
                            f"{_percent(self.max_loss_fraction)}", f)
        return None
