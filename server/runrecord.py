"""A run's rows in the loop process: the frame not yet sent, and the run's metrics so far.

    record = RunRecord(scenario, rig, columns, frame)
    every tick:  full = record.add(row)        # (first index, rows) once a frame is full
    at the end:  rest = record.rest()          # the last, partial frame, or None
                 metrics = record.metrics(airborne_s, status, trip, events)

The loop holds one frame of rows (frame rows × len(columns) float64) and hands every full
frame both to the message pipe and to the metrics (docs/physics.md §14).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sim.params import RigConfig
from sim.scenario import Scenario
from sim.simulator import Trace, metrics_of


class RunRecord:
    """The frame being filled and the rows the metrics need (module docstring)."""

    def __init__(self, scenario: Scenario, rig: RigConfig, columns: tuple[str, ...],
                 frame: int) -> None:
        if frame < 1:
            raise ValueError(f"a frame holds at least one row, got {frame}")
        self.scenario, self.rig, self.columns = scenario, rig, columns
        self._frame = np.empty((frame, len(columns)))
        self._filled = 0
        self.rows = 0
        """Rows added so far (the next row's index)."""
        self._chunks: list[np.ndarray] = []

    def add(self, row: np.ndarray) -> tuple[int, np.ndarray] | None:
        """Add the next row; (index of the frame's first row, the frame's rows) when this
        row filled the frame, else None (the caller must not change those rows)."""
        self._frame[self._filled] = row
        self._filled += 1
        self.rows += 1
        if self._filled < len(self._frame):
            return None
        return self._take()

    def rest(self) -> tuple[int, np.ndarray] | None:
        """The rows added since the last frame, as `add` returns a frame; None if none."""
        return self._take() if self._filled else None

    def _take(self) -> tuple[int, np.ndarray]:
        rows = self._frame[:self._filled].copy()
        self._filled = 0
        self._chunks.append(rows)
        return self.rows - len(rows), rows

    def metrics(self, airborne_s: float, status: str, trip: dict[str, Any] | None,
                events: list[dict[str, Any]]) -> dict[str, float] | None:
        """The metrics of every row taken (docs/physics.md §14); None with no rows.
        ValueError or ArithmeticError when they cannot be computed."""
        if self._filled:
            raise RuntimeError("rows not yet taken: call rest() first")
        if not self._chunks:
            return None
        data = np.concatenate(self._chunks)
        trace = Trace(data=data, rate_hz=self.scenario.control_rate_hz,
                      airborne_s=airborne_s, status=status, trip=trip, events=events,
                      columns=self.columns)
        return metrics_of(trace, self.scenario, self.rig)
