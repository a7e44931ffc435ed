"""Tick lateness (and round trips) in log-spaced bins: O(1) per value, percentiles of a whole
run however long it is."""

from __future__ import annotations

import bisect
import itertools
import math


class Lateness:
    """Tick lateness in log-spaced bins (PER_DECADE a decade from LOW_S): O(1) per tick and
    percentiles over a whole run, however long, within 2.3 % (a bin's upper edge)."""

    PER_DECADE = 100
    LOW_S = 1e-8
    BINS = 1 + 10 * PER_DECADE  # 10 ns … 100 s

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.counts = [0] * self.BINS
        self.n = 0
        self.max_s = 0.0
        self.overruns = 0

    def add(self, late_s: float) -> None:
        self.n += 1
        self.max_s = max(self.max_s, late_s)
        self.overruns += late_s > self.period_s
        i = 0
        if late_s > self.LOW_S:
            i = min(self.BINS - 1, 1 + int(math.log10(late_s / self.LOW_S) * self.PER_DECADE))
        self.counts[i] += 1

    def quantile_s(self, q: float) -> float:
        """The q-quantile, as the upper edge of its bin (never above the largest value)."""
        if self.n == 0:
            return 0.0
        rank = max(1, math.ceil(q * self.n))
        i = bisect.bisect_left(list(itertools.accumulate(self.counts)), rank)
        return min(self.LOW_S * math.pow(10.0, i / self.PER_DECADE), self.max_s)
