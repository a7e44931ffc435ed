"""The preview of a test before it runs: its road zr(t) and its reference signal on the tick
grid, without simulating (docs/dashboard.md §Test, docs/api.md POST /api/preview).

The signals are the validated scenario's own shapes (sim.road, sim.iso8608), evaluated with
their ``evaluate`` at the run's ticks

    t_k = k / control_rate_hz,  k = 0 … ticks − 1   (Scenario.ticks)

    zr          the road [m]
    zsusp_ref   the suspension-deflection reference of a position_pid test [m]
    f_ref       the force reference of a force_pid test [N]
    v_ref       the coil voltage of an open_loop test [V]

A test of more than ``max_points`` ticks is decimated by min/max per bucket: the ticks are
cut into B = ⌈ticks / b⌉ consecutive buckets of b = ⌈ticks / ⌊max_points/2⌋⌉ ticks (the last
one may be shorter), and each bucket gives two points, at the times of its first and its
last tick; for each series the two values are the bucket's minimum and maximum, the one that
comes first in the bucket first. So a bump of a few ticks, or a 15 Hz sine of which no
bucket holds a whole period, keeps its extremes exactly (the largest value of the preview is
the largest of the tick grid), drawn at most one bucket (b ticks) away from its own time.
The work is bounded by the scenario's own bound on ticks (sim.scenario.MAX_TICKS) and is
done in chunks of whole buckets, so its memory does not grow with the run's length.

An iso8608 road is not read from its compiled table (tabulated five times finer than a 1 kHz
tick over the whole run: for a long run that table costs more than the preview) but is its
sum of cosines itself, evaluated at the ticks with the table's own routine
(sim.signalprogram.cosine_table, each chunk's phases advanced to its first tick), minus the
same Σ Aᵢ·cos φᵢ; the run's table interpolates that sum within 1e-7 of its RMS
(tests/sim/test_road.py). The last few previews of a worker are remembered (`preview` is an
LRU cache on the scenario's signals), so an edit of anything but the road or the reference
costs nothing.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sim.iso8608 import Iso8608
from sim.scenario import Scenario
from sim.shape import Array, Shape
from sim.signalprogram import cosine_table

MAX_POINTS = 2000
"""Default and largest number of points of a preview's series."""
CHUNK_TICKS = 1 << 16
"""Ticks evaluated at once (rounded to whole buckets)."""
REFERENCE_SERIES = {"position_pid": "zsusp_ref", "force_pid": "f_ref", "open_loop": "v_ref"}
"""The name of a controller's reference series, by controller kind."""


@dataclass(frozen=True)
class Series:
    """One previewed signal: its name (``zr``, ``zsusp_ref``, ``f_ref``, ``v_ref``), unit and
    values at ``Preview.t_s``."""

    name: str
    unit: str
    values: Array


@dataclass(frozen=True)
class Preview:
    """The preview of a test: times [s] and the series drawn at them; ``ticks`` is the run's
    number of ticks and ``decimated`` whether the series are min/max per bucket."""

    rate_hz: float
    duration_s: float
    ticks: int
    decimated: bool
    t_s: Array
    series: tuple[Series, ...]

    def to_mapping(self) -> dict[str, object]:
        """The JSON answer of POST /api/preview."""
        return {
            "rate_hz": self.rate_hz,
            "duration_s": self.duration_s,
            "ticks": self.ticks,
            "decimated": self.decimated,
            "t_s": self.t_s.tolist(),
            "series": [{"name": s.name, "unit": s.unit, "values": s.values.tolist()}
                       for s in self.series],
        }


def signals(scenario: Scenario) -> tuple[tuple[str, Shape], ...]:
    """The (series name, shape) pairs a preview of this test draws: the road, then the
    controller's reference or commanded voltage when it has one."""
    out: list[tuple[str, Shape]] = [("zr", scenario.road)]
    reference = scenario.controller.reference
    if reference is not None:
        out.append((REFERENCE_SERIES[scenario.controller.kind], reference))
    return tuple(out)


def bucket_ticks(ticks: int, max_points: int) -> int:
    """Ticks per bucket: 1 (no decimation) if ticks <= max_points, else ⌈ticks/⌊max_points/2⌋⌉."""
    if ticks <= max_points:
        return 1
    return math.ceil(ticks / (max_points // 2))


def min_max(values: Array, b: int) -> tuple[Array, Array]:
    """Per bucket of ``b`` consecutive values (the last may be shorter): (first, second), the
    bucket's minimum and maximum in the order they occur (the minimum first on a tie)."""
    n = values.size
    buckets = -(-n // b)
    padded = np.pad(values, (0, buckets * b - n), mode="edge").reshape(buckets, b)
    lo_at = padded.argmin(axis=1)
    hi_at = padded.argmax(axis=1)
    rows = np.arange(buckets)
    lo, hi = padded[rows, lo_at], padded[rows, hi_at]
    min_first = lo_at <= hi_at
    return np.where(min_first, lo, hi), np.where(min_first, hi, lo)


Values = Callable[[int, int], Array]
"""(first tick, count) -> the signal's values at those ticks."""


def tick_values(shape: Shape, rate_hz: float) -> Values:
    """The function giving ``shape``'s values at ticks k0 … k0 + n − 1 (t = k / rate_hz)."""
    if isinstance(shape, Iso8608):
        n_cycles, amplitude, phase = shape.components_table()
        omega = 2.0 * math.pi * n_cycles * shape.speed_mps
        offset = float(amplitude @ np.cos(phase))

        def road(k0: int, n: int) -> Array:
            shifted = phase + omega * (k0 / rate_hz)
            return cosine_table(omega, amplitude, shifted, 1.0 / rate_hz, n)[:, 0] - offset

        return road
    return lambda k0, n: shape.evaluate(np.arange(k0, k0 + n) / rate_hz)[0]


def preview(scenario: Scenario, max_points: int = MAX_POINTS) -> Preview:
    """The road and reference of ``scenario`` at its ticks, decimated to at most
    ``max_points`` points (2 to MAX_POINTS) by min/max per bucket (module docstring)."""
    if not 2 <= max_points <= MAX_POINTS:
        raise ValueError(f"max_points must be from 2 to {MAX_POINTS}, got {max_points}")
    return _preview(signals(scenario), scenario.ticks, scenario.control_rate_hz,
                    scenario.duration_s, max_points)


@functools.lru_cache(maxsize=8)
def _preview(pairs: tuple[tuple[str, Shape], ...], ticks: int, rate: float,
             duration_s: float, max_points: int) -> Preview:
    values = [tick_values(shape, rate) for _, shape in pairs]
    b = bucket_ticks(ticks, max_points)
    if b == 1:
        t = np.arange(ticks) / rate
        return Preview(rate, duration_s, ticks, False, t,
                       tuple(Series(name, shape.unit, f(0, ticks))
                             for f, (name, shape) in zip(values, pairs, strict=True)))
    buckets = -(-ticks // b)
    starts = np.arange(buckets) * b
    ends = np.minimum(starts + b, ticks) - 1
    t_out = np.column_stack([starts, ends]).ravel() / rate
    out = [np.empty(2 * buckets) for _ in pairs]
    per_chunk = max(1, CHUNK_TICKS // b)
    for c0 in range(0, buckets, per_chunk):
        c1 = min(buckets, c0 + per_chunk)
        k0 = c0 * b
        for series, f in zip(out, values, strict=True):
            first, second = min_max(f(k0, min(c1 * b, ticks) - k0), b)
            series[2 * c0:2 * c1:2] = first
            series[2 * c0 + 1:2 * c1:2] = second
    return Preview(rate, duration_s, ticks, True, t_out,
                   tuple(Series(name, shape.unit, series)
                         for series, (name, shape) in zip(out, pairs, strict=True)))
