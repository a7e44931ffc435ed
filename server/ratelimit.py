"""A stream client's message rate limit: a token bucket and a flood latch, time as an argument.

Pure state machine (no clock, no socket): the caller passes the time of each message, in
seconds on any monotonic clock, and gets a verdict (server.stream feeds it
``time.monotonic()`` for every message a WebSocket client sends).

    tokens(t) = min(burst, tokens(t0) + rate·(t − t0))          the bucket, full at start
    a message takes one token: ACCEPT; with less than one token it is IGNORED
    excess(t) = max(0, excess(t0) − rate·(t − t0)) + 1 per ignored message
    excess > burst: CLOSE (the client keeps flooding), and every later message is CLOSE

So a client may send `burst` messages at once and `rate` per second for ever; what it sends
beyond that is ignored (no answer at all); a client whose ignored messages outrun the rate by
more than `burst` (a long-run rate above 2·rate, or a burst above 2·burst) is to be closed,
with WebSocket close code 1008 (policy violation) and CLOSE_REASON. A flood of thousands of
messages a second is closed after about 2·burst messages.
"""

from __future__ import annotations

import enum
import math

CLOSE_CODE = 1008
CLOSE_REASON = "message rate limit exceeded"
_EPS = 1e-9


class Verdict(enum.StrEnum):
    ACCEPT = "accept"
    IGNORE = "ignore"
    CLOSE = "close"


class MessageLimit:
    """One client's limit: `rate_per_s` messages a second, bursts of `burst`."""

    def __init__(self, rate_per_s: float, burst: int) -> None:
        if not (math.isfinite(rate_per_s) and rate_per_s > 0):
            raise ValueError(f"rate_per_s must be a finite number > 0, got {rate_per_s!r}")
        if burst < 1:
            raise ValueError(f"burst must be >= 1, got {burst!r}")
        self.rate_per_s = float(rate_per_s)
        self.burst = int(burst)
        self.tokens = float(burst)
        self.excess = 0.0
        self.ignored = 0
        self.closed = False
        self._last: float | None = None

    def message(self, now_s: float) -> Verdict:
        """The verdict on a message that came at `now_s` (times never decrease; an earlier
        time counts as no time passed)."""
        if self.closed:
            return Verdict.CLOSE
        if self._last is not None and now_s > self._last:
            refill = (now_s - self._last) * self.rate_per_s
            self.tokens = min(float(self.burst), self.tokens + refill)
            self.excess = max(0.0, self.excess - refill)
        if self._last is None or now_s > self._last:
            self._last = now_s
        if self.tokens >= 1.0 - _EPS:  # a client at exactly the rate: no rounding against it
            self.tokens = max(0.0, self.tokens - 1.0)
            return Verdict.ACCEPT
        self.ignored += 1
        self.excess += 1.0
        if self.excess > self.burst:
            self.closed = True
            return Verdict.CLOSE
        return Verdict.IGNORE
