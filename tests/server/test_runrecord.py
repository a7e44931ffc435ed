"""A run's rows in the loop process (server.runrecord): frames, the rest, the metrics, and
memory that does not grow with the run."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from server.runrecord import RunRecord
from sim.params import RigConfig
from sim.presets import preset
from sim.scenario import scenario_from_mapping
from sim.simulator import COLUMNS, Simulator, metrics_of


def test_frames_are_contiguous_and_the_metrics_those_of_the_whole_trace() -> None:
    scenario = scenario_from_mapping(dict(preset("bump-lqr"), duration_s=0.6))
    rig = RigConfig()
    trace = Simulator(scenario, rig).run()
    record = RunRecord(scenario, rig, COLUMNS, 25)
    frames = [f for row in trace.data if (f := record.add(row)) is not None]
    assert len(frames) == len(trace.data) // 25 == 24
    rest = record.rest()
    assert rest is not None and rest[0] == 600 and len(rest[1]) == 1
    assert record.rest() is None
    at = 0
    for first, rows in [*frames, rest]:
        assert first == at
        at += len(rows)
    joined = np.concatenate([rows for _, rows in [*frames, rest]])
    assert np.array_equal(joined, trace.data, equal_nan=True)
    assert record.metrics(trace.airborne_s) == metrics_of(trace, scenario, rig)


def test_no_rows_no_metrics_and_a_partial_frame_must_be_taken_first() -> None:
    scenario = scenario_from_mapping(preset("bump-lqr"))
    record = RunRecord(scenario, RigConfig(), COLUMNS, 4)
    assert record.rest() is None
    assert record.metrics(0.0) is None
    assert record.add(np.zeros(len(COLUMNS))) is None
    with pytest.raises(RuntimeError, match="rest"):
        record.metrics(0.0)
    with pytest.raises(ValueError, match="at least one row"):
        RunRecord(scenario, RigConfig(), COLUMNS, 0)


def test_the_record_holds_one_frame_however_many_rows_went_through() -> None:
    scenario = scenario_from_mapping(dict(preset("bump-lqr"), duration_s=100.0))
    record = RunRecord(scenario, RigConfig(), COLUMNS, 25)
    row = np.zeros(len(COLUMNS))
    tracemalloc.start()
    try:
        for _ in range(2_000):
            record.add(row)
        base, _ = tracemalloc.get_traced_memory()
        for _ in range(20_000):  # 3.5 MB of rows
            record.add(row)
        grown = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
    assert record.rows == 22_000
    assert grown < 100_000, grown  # bytes: a handful of small objects, not the rows
