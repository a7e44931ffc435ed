"""A run's rows in the loop process: the frame not yet sent, and the run's metrics so far.

    record = RunRecord(scenario, rig, columns, frame)
    every tick:  full = record.add(row)        # (first index, rows) once a frame is full
    at the end:  rest = record.rest()          # the last, partial frame, or None
                 metrics = record.metrics(airborne_s)

The loop holds one frame of rows (frame rows × len(columns) float64: 4.4 KB for 25 rows of
22 columns) and hands every full frame both to the message pipe and to the run's
sim.runmetrics.MetricsAccumulator, whose state does not grow with the run: the metrics
(docs/physics.md §14) of every row, in memory bounded whatever the run's length.
"""

from __future__ import annotations

import numpy as np

from sim.params import RigConfig
from sim.runmetrics import MetricsAccumulator
from sim.scenario import Scenario


class RunRecord:
    """The frame being filled and the run's metrics so far (module docstring)."""

    def __init__(self, scenario: Scenario, rig: RigConfig, columns: tuple[str, ...],
                 frame: int) -> None:
        if frame < 1:
            raise ValueError(f"a frame holds at least one row, got {frame}")
        self.columns = columns
        self._frame = np.empty((frame, len(columns)))
        self._filled = 0
        self.rows = 0
        """Rows added so far (the next row's index)."""
        self._metrics = MetricsAccumulator(scenario, rig, columns)

    def add(self, row: np.ndarray) -> tuple[int, np.ndarray] | None:
        """Add the next row; (index of the frame's first row, the frame's rows) when this
        row filled the frame, else None. The rows returned are the caller's."""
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
        self._metrics.add(rows)
        return self.rows - len(rows), rows

    def metrics(self, airborne_s: float) -> dict[str, float] | None:
        """The metrics of every row taken (docs/physics.md §14); None with no rows.
        ValueError or ArithmeticError when they cannot be computed."""
        if self._filled:
            raise RuntimeError("rows not yet taken: call rest() first")
        if self.rows == 0:
            return None
        return self._metrics.result(airborne_s=airborne_s)
