"""server/recorder.py: the stall watch on a fake clock, and the writer thread against a real
Store on a real folder, made full with SQLite's own size cap (Store.limit_size, i.e.
PRAGMA max_page_count) and stalled with a real lock held by another connection."""

from __future__ import annotations

import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from server.recorder import Recorder, StallWatch, StorageFailure, StorageUnavailableError
from server.store import DATABASE, Store
from sim.simulator import COLUMNS

WIDTH = len(COLUMNS)
SCENARIO = {"name": "bump", "duration_s": 3.0}


def rows(first: int, n: int) -> np.ndarray:
    return (np.arange(first * WIDTH, (first + n) * WIDTH, dtype=np.float64) / 3.0
            ).reshape(n, WIDTH)


def status(store: Store, run_id: int) -> str | None:
    run = store.get_run(run_id)
    return None if run is None else str(run["status"])


def until(condition: Callable[[], bool], timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "the condition never came true"
        time.sleep(0.01)


# -- the stall watch (pure) ------------------------------------------------------------------


def test_a_write_longer_than_the_limit_is_a_stall_and_only_while_it_lasts() -> None:
    w = StallWatch(3.0)
    assert not w.stalled(100.0)
    assert w.going_for(100.0) == 0.0
    w.begin(100.0)
    assert not w.stalled(103.0)  # exactly the limit is not beyond it
    assert w.stalled(103.000001)
    assert w.going_for(104.5) == 4.5
    w.end(105.0)
    assert not w.stalled(1000.0)
    assert w.longest_s == 5.0
    w.begin(200.0)
    w.end(200.5)
    assert w.longest_s == 5.0
    assert w.going_for(199.0) == 0.0


def test_the_stall_limit_must_be_positive() -> None:
    with pytest.raises(ValueError, match="limit_s must be > 0"):
        StallWatch(0.0)


# -- the recorder on a real store ---------------------------------------------------------


class Failures:
    def __init__(self) -> None:
        self.seen: list[StorageFailure] = []
        self.lock = threading.Lock()

    def __call__(self, failure: StorageFailure) -> None:
        with self.lock:
            self.seen.append(failure)


@pytest.fixture
def store(tmp_path: Path) -> Iterator[Store]:
    with Store(tmp_path / "data") as opened:
        yield opened


def recorder_on(store: Store, failures: Failures, **kw: Any) -> Recorder:
    kw.setdefault("stall_s", 3.0)
    kw.setdefault("commit_interval_s", 0.01)
    kw.setdefault("retry_interval_s", 0.05)
    kw.setdefault("probe_bytes", 64 * 1024)
    recorder = Recorder(store, on_failure=failures, **kw)
    recorder.start()
    return recorder


def new_run(recorder: Recorder) -> int:
    return recorder.create_run("bump", SCENARIO, {}, COLUMNS, 1000.0, "realtime",
                               timeout_s=10.0)


def test_writes_arrive_in_order_and_samples_in_blocks(store: Store) -> None:
    failures = Failures()
    recorder = recorder_on(store, failures)
    try:
        run_id = new_run(recorder)
        recorder.finish(run_id + 1, "failed", None, "no such run")  # a writer's bug: logged,
        recorder.mark_running(run_id)  # and the recording goes on
        for first in range(0, 1000, 25):
            recorder.append(run_id, first, rows(first, 25))
        recorder.add_event(run_id, {"index": 999, "t": 0.999, "kind": "finished"})
        recorder.finish(run_id, "finished", {"rms": 1.0}, None)
        assert recorder.ended(run_id) is None  # the store works: its own status counts
        until(lambda: status(store, run_id) == "finished")
    finally:
        assert recorder.close()
    run = store.get_run(run_id)
    assert run is not None
    assert (run["status"], run["n_samples"]) == ("finished", 1000)
    assert [e["kind"] for e in run["events"]] == ["finished"]
    np.testing.assert_array_equal(store.read_samples(run_id), rows(0, 1000))
    assert failures.seen == []


def test_a_full_database_latches_once_keeps_what_was_stored_and_owes_the_end(
        store: Store) -> None:
    failures = Failures()
    recorder = recorder_on(store, failures)
    try:
        before = new_run(recorder)  # a whole earlier run, which must survive
        recorder.append(before, 0, rows(0, 500))
        recorder.finish(before, "finished", {"rms": 2.0}, None)
        until(lambda: status(store, before) == "finished")
        kept = store.read_samples(before)
        store.limit_size(store.size_bytes() + 64 * 1024)  # room for ~300 rows more
        run_id = new_run(recorder)
        recorder.mark_running(run_id)
        first = 0
        while recorder.failure is None:
            recorder.append(run_id, first, rows(first, 100))
            first += 100
            time.sleep(0.02)
            assert first < 100_000, "the store never filled"
        failure = recorder.failure
        assert failure is not None
        assert failure.reason.startswith("storage: database or disk is full (OperationalError "
                                         f"while storing samples of run {run_id})")
        # more writes while full: samples dropped, the end owed and reported meanwhile
        recorder.append(run_id, first, rows(first, 100))
        recorder.add_event(run_id, {"index": first, "t": first / 1000, "kind": "trip",
                                    "reason": failure.reason})
        recorder.finish(run_id, "failed", None, f"{failure.reason}; the run was stopped")
        time.sleep(0.3)  # several retries, all failing
        assert recorder.ended(run_id) == ("failed", f"{failure.reason}; the run was stopped")
        assert recorder.failure is failure
        assert failures.seen == [failure]  # once per latch
        assert recorder.probe(timeout_s=10.0) is failure
        with pytest.raises(StorageUnavailableError, match="database or disk is full"):
            new_run(recorder)
        stored = store.sample_count(run_id)
        assert 0 < stored < first
        np.testing.assert_array_equal(store.read_samples(run_id), rows(0, stored))
        assert store.get_run(run_id)["status"] == "running"  # type: ignore[index]
        # room again: the owed writes go through in order and the latch clears
        store.limit_size(1 << 30)
        until(lambda: recorder.failure is None)
        assert recorder.ended(run_id) is None
        run = store.get_run(run_id)
        assert run is not None
        assert (run["status"], run["error"]) == ("failed", f"{failure.reason}; the run was "
                                                           "stopped")
        assert [e["kind"] for e in run["events"]] == ["trip"]
        assert run["n_samples"] == stored  # nothing after the gap
        assert recorder.dropped[run_id] == first + 100 - stored
        np.testing.assert_array_equal(store.read_samples(before), kept)
        assert store.get_run(before)["status"] == "finished"  # type: ignore[index]
        assert new_run(recorder) > run_id  # new runs again
        assert failures.seen == [failure]
    finally:
        assert recorder.close()


def test_a_write_stalled_past_the_limit_latches_and_clears_when_it_returns(
        store: Store) -> None:
    failures = Failures()
    recorder = recorder_on(store, failures, stall_s=2.0)
    try:
        run_id = new_run(recorder)
        # another connection holds the write lock: the recorder's next write waits on it
        # (up to SQLite's busy timeout), as it would on a frozen disk
        other = sqlite3.connect(store.path.parent / DATABASE, isolation_level=None)
        other.execute("BEGIN IMMEDIATE")
        try:
            recorder.append(run_id, 0, rows(0, 10))
            until(lambda: recorder.write_going_for(time.monotonic()) > 0.0)
            now = time.monotonic()
            assert recorder.check(now) is None
            failure = recorder.check(now + 2.5)  # time as an argument: 2.5 s later
            assert failure is not None
            assert failure.reason.startswith("storage: a write has not returned for ")
            assert "(limit storage_stall_s = 2 s)" in failure.reason
            assert failures.seen == [failure]
            recorder.finish(run_id, "failed", None, "stalled")
            assert recorder.ended(run_id) == ("failed", "stalled")
        finally:
            other.execute("COMMIT")
            other.close()
        until(lambda: recorder.failure is None)  # the probe after the write came back
        assert recorder.ended(run_id) is None
        until(lambda: status(store, run_id) == "failed")
        assert store.sample_count(run_id) == 10  # the stalled write went through
    finally:
        assert recorder.close()
