"""server/store.py: runs, events and samples in SQLite (docs/storage.md)."""

from __future__ import annotations

import io
import json
import multiprocessing
import os
import signal
import sqlite3
import threading
import time
from collections.abc import Iterator
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from waiting import wait_until

from server import storeschema, tracecsv
from server.cli import main
from server.store import (
    DATABASE,
    INTERRUPTED,
    PROBE_FILE,
    STATUSES,
    Store,
    StoreBusyError,
    UnknownRunError,
)
from sim.presets import preset
from sim.scenario import scenario_from_mapping
from sim.simulator import COLUMNS, Simulator

WIDTH = len(COLUMNS)
SCENARIO = {"name": "bump", "road": {"kind": "bump", "height_m": 0.02}, "duration_s": 3.0}
PARAMETERS = {"rig": [{"name": "sprung_mass_kg", "value": 7.088, "unit": "kg"}]}


def pattern(first: int, n: int, width: int = WIDTH) -> np.ndarray:
    """Rows first … first + n − 1 of a deterministic trace whose every value is distinct."""
    cells = np.arange(first * width, (first + n) * width, dtype=np.float64)
    return (cells / 7.0 - 1000.0).reshape(n, width)


def new_run(store: Store, name: str = "bump", rate_hz: float = 1000.0) -> int:
    return store.create_run(name, SCENARIO, PARAMETERS, COLUMNS, rate_hz, "realtime")


def csv_text(store: Store, run_id: int, chunk_rows: int = 8192) -> str:
    return "".join(store.iter_csv(run_id, chunk_rows))


def parse(text: str) -> np.ndarray:
    """The rows of a trace CSV, read back with float() (which reads "nan" and "inf")."""
    header, *lines = text.split("\n")
    assert header + "\n" == tracecsv.header_line() and lines[-1] == ""
    rows = [[float(cell) for cell in line.split(",")] for line in lines[:-1]]
    return np.array(rows, dtype=np.float64).reshape(-1, WIDTH)


@pytest.fixture
def store(tmp_path: Path) -> Iterator[Store]:
    with Store(tmp_path / "data") as opened:
        yield opened


# --- the file ---------------------------------------------------------------------------


def test_schema_and_settings(tmp_path: Path) -> None:
    with Store(tmp_path / "data") as store:
        assert store.recovered == 0
        db = store._writer
        assert db is not None
        assert db.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL
        assert db.execute("PRAGMA foreign_keys").fetchone()[0] == 1
    db = sqlite3.connect(tmp_path / "data" / DATABASE)
    try:
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"  # kept in the file
        tables = {
            name: [row[1] for row in db.execute(f"PRAGMA table_info({name})")]
            for (name,) in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")
            if not name.startswith("sqlite_")
        }
    finally:
        db.close()
    assert set(tables) == {"runs", "events", "samples"}
    assert {"id", "name", "status", "error", "created_at", "started_at", "ended_at",
            "duration_s", "scenario", "parameters", "metrics", "columns", "rate_hz",
            "pace"} <= set(tables["runs"])  # fmt: skip
    assert tables["events"] == ["run_id", "seq", "index", "t", "kind", "data"]
    assert tables["samples"] == ["run_id", "first_index", "n_rows", "data"]


def test_reopening_keeps_everything(tmp_path: Path) -> None:
    with Store(tmp_path) as store:
        run_id = new_run(store)
        store.mark_running(run_id)
        store.append_samples(run_id, 0, pattern(0, 10))
        store.finish(run_id, "finished", {"rms_acc_s": 1.5})
    with Store(tmp_path) as store:
        assert store.recovered == 0
        run = store.get_run(run_id)
        assert run is not None and run["status"] == "finished"
        assert run["metrics"] == {"rms_acc_s": 1.5}
        assert np.array_equal(store.read_samples(run_id), pattern(0, 10))


def test_one_process_owns_the_folder(tmp_path: Path) -> None:
    store = Store(tmp_path)
    with pytest.raises(StoreBusyError, match="in use by another quartercar process"):
        Store(tmp_path)
    store.close()
    store.close()  # again: nothing happens
    with pytest.raises(RuntimeError, match="closed"):
        store.get_run(1)
    with pytest.raises(RuntimeError, match="closed"):
        new_run(store)
    Store(tmp_path).close()  # free again


# --- runs -------------------------------------------------------------------------------


def test_run_round_trip(store: Store) -> None:
    scenario = {**SCENARIO, "note": "µ-Δ ✓", "nested": {"list": [1, 2.5, None, True]}}
    parameters = {"rig": [{"name": "m", "value": np.float64(7.088)}], "K": np.array([1.0, 2.0])}
    run_id = store.create_run("bump-lqr", scenario, parameters, COLUMNS, 1000, "fast")
    run = store.get_run(run_id)
    assert run is not None
    assert run["id"] == run_id and run["name"] == "bump-lqr" and run["status"] == "queued"
    assert run["scenario"] == scenario
    assert run["parameters"] == {"rig": [{"name": "m", "value": 7.088}], "K": [1.0, 2.0]}
    assert run["columns"] == list(COLUMNS)
    assert run["rate_hz"] == 1000.0 and run["pace"] == "fast"
    assert run["metrics"] is None and run["error"] is None and run["events"] == []
    assert run["duration_s"] == 0.0 and run["started_at"] is None
    created = datetime.fromisoformat(run["created_at"])
    assert run["created_at"].endswith("Z") and created.utcoffset() is not None
    assert abs(time.time() - created.timestamp()) < 60

    store.mark_running(run_id)
    running = store.get_run(run_id)
    assert running is not None and running["status"] == "running" and running["started_at"]
    metrics = {"rms_acc_s": np.float64(0.25), "amplitude_ratio": float("nan"), "n": np.int64(3)}
    store.finish(run_id, "failed", metrics, "the state is no longer finite")
    ended = store.get_run(run_id)
    assert ended is not None and ended["status"] == "failed" and ended["ended_at"]
    assert ended["error"] == "the state is no longer finite"
    assert ended["metrics"] == {"rms_acc_s": 0.25, "amplitude_ratio": None, "n": 3}
    json.dumps(ended, allow_nan=False)  # strict JSON, as the HTTP API sends it


def test_statuses_are_those_of_the_api(store: Store) -> None:
    assert set(STATUSES) == {
        "queued", "running", "finished", "stopped", "estopped", "tripped", "failed",
        "interrupted",
    }  # fmt: skip
    run_id = new_run(store)
    for bad in ("done", "FINISHED", "", "queued", "running"):
        with pytest.raises(ValueError, match=r"status|ends as"):
            store.finish(run_id, bad)
    store.finish(run_id, "stopped")  # a queued run may end without starting
    with pytest.raises(ValueError, match="already ended \\(stopped\\)"):
        store.finish(run_id, "finished")
    with pytest.raises(ValueError, match="only a queued run can start"):
        store.mark_running(run_id)
    with pytest.raises(UnknownRunError, match="no run with id 999"):
        store.finish(999, "finished")
    with pytest.raises(UnknownRunError):
        store.mark_running(999)
    # the database refuses any other status too, whoever writes it
    with pytest.raises(sqlite3.IntegrityError), store._write() as db:
        db.execute("UPDATE runs SET status = 'done' WHERE id = ?", (run_id,))


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"pace": "slow"}, "pace must be one of realtime, fast"),
        ({"rate_hz": 0.0}, "rate_hz must be a finite number > 0"),
        ({"rate_hz": float("nan")}, "rate_hz"),
        ({"rate_hz": True}, "rate_hz"),
        ({"columns": ["t", "t"]}, "distinct"),
        ({"columns": []}, "non-empty"),
        ({"columns": "t"}, "non-empty"),
        ({"columns": ["t", "a,b"]}, "plain CSV header field"),
        ({"scenario": [1, 2]}, "scenario must be a mapping"),
        ({"name": 3}, "name must be text"),
    ],
)
def test_create_run_refuses_bad_arguments(
    store: Store, change: dict[str, Any], match: str
) -> None:
    arguments: dict[str, Any] = {
        "name": "x", "scenario": SCENARIO, "parameters": PARAMETERS, "columns": COLUMNS,
        "rate_hz": 1000.0, "pace": "realtime", **change,
    }  # fmt: skip
    with pytest.raises(ValueError, match=match):
        store.create_run(**arguments)
    assert store.list_runs() == []


def test_list_newest_first(store: Store) -> None:
    ids = [new_run(store, f"run-{i}") for i in range(5)]
    store.append_samples(ids[1], 0, pattern(0, 2001))
    store.finish(ids[1], "finished", {"rms_acc_s": 2.0})
    runs = store.list_runs()
    assert [r["id"] for r in runs] == ids[::-1]
    assert set(runs[0]) == {"id", "name", "status", "created_at", "duration_s", "metrics",
                            "notes", "controller", "gains"}
    second = runs[-2]
    assert second["name"] == "run-1" and second["status"] == "finished"
    assert second["duration_s"] == 2.0 and second["metrics"] == {"rms_acc_s": 2.0}
    assert [r["id"] for r in store.list_runs(limit=2)] == ids[:-3:-1]
    with pytest.raises(ValueError, match="limit"):
        store.list_runs(limit=0)


def test_unknown_runs_read_as_nothing(store: Store) -> None:
    assert store.list_runs() == []
    assert store.get_run(1) is None
    assert store.sample_count(1) == 0
    assert list(store.iter_csv(1)) == []
    assert store.read_samples(1).shape == (0, 0)


# --- events -----------------------------------------------------------------------------


def test_events_keep_their_order_and_fields(store: Store) -> None:
    run_id = new_run(store)
    events = [
        {"index": 0, "t": 0.0, "kind": "gain_change", "loop": "force_pid",
         "gains": {"kp": 0.4, "ki": np.float64(40.0), "kd": 0.0}},
        {"index": np.int64(1500), "t": np.float64(1.5), "kind": "trip", "reason": "force"},
        {"index": 1500, "t": 1.5, "kind": "estop"},
        {"index": 900, "t": 0.9, "kind": "note", "error": None},  # added later, kept later
    ]  # fmt: skip
    assert [store.add_event(run_id, e) for e in events] == [0, 1, 2, 3]
    run = store.get_run(run_id)
    assert run is not None
    assert run["events"] == [
        {"index": 0, "t": 0.0, "kind": "gain_change", "loop": "force_pid",
         "gains": {"kp": 0.4, "ki": 40.0, "kd": 0.0}},
        {"index": 1500, "t": 1.5, "kind": "trip", "reason": "force"},
        {"index": 1500, "t": 1.5, "kind": "estop"},
        {"index": 900, "t": 0.9, "kind": "note", "error": None},
    ]  # fmt: skip
    other = new_run(store)
    assert store.add_event(other, {"index": 0, "t": 0.0, "kind": "finished"}) == 0


@pytest.mark.parametrize(
    ("event", "match"),
    [
        ({"t": 0.0, "kind": "x"}, "index"),
        ({"index": -1, "t": 0.0, "kind": "x"}, "index"),
        ({"index": 1.5, "t": 0.0, "kind": "x"}, "index"),
        ({"index": True, "t": 0.0, "kind": "x"}, "index"),
        ({"index": 0, "t": float("nan"), "kind": "x"}, "t must be a finite number"),
        ({"index": 0, "kind": "x"}, "t must"),
        ({"index": 0, "t": 0.0, "kind": ""}, "kind"),
        ({"index": 0, "t": 0.0}, "kind"),
    ],
)
def test_bad_events_are_refused(store: Store, event: dict[str, Any], match: str) -> None:
    run_id = new_run(store)
    with pytest.raises(ValueError, match=match):
        store.add_event(run_id, event)
    with pytest.raises(UnknownRunError):
        store.add_event(run_id + 1, {"index": 0, "t": 0.0, "kind": "x"})


# --- samples ----------------------------------------------------------------------------


def test_samples_must_be_contiguous(store: Store) -> None:
    run_id = new_run(store)
    store.mark_running(run_id)
    store.append_samples(run_id, 0, pattern(0, 10))
    for first in (0, 5, 11, 20):  # overlap, gap, or a repeat of the first chunk
        with pytest.raises(ValueError, match="samples continue at index 10"):
            store.append_samples(run_id, first, pattern(first, 10))
    with pytest.raises(ValueError, match=f"has {WIDTH} columns"):
        store.append_samples(run_id, 10, pattern(10, 10, WIDTH - 1))
    with pytest.raises(ValueError, match="two-dimensional"):
        store.append_samples(run_id, 10, pattern(10, 1)[0])
    with pytest.raises(ValueError, match="first_index"):
        store.append_samples(run_id, -1, pattern(0, 1))
    with pytest.raises(UnknownRunError):
        store.append_samples(run_id + 1, 0, pattern(0, 1))
    store.append_samples(run_id, 10, pattern(10, 0))  # nothing to store: nothing happens
    assert store.sample_count(run_id) == 10  # the refused appends left no trace
    store.append_samples(run_id, 10, pattern(10, 5).astype(np.float32).astype(">f8"))
    assert store.sample_count(run_id) == 15
    store.finish(run_id, "stopped")
    with pytest.raises(ValueError, match="has ended \\(stopped\\)"):
        store.append_samples(run_id, 15, pattern(15, 1))
    expected = np.concatenate([pattern(0, 10), pattern(10, 5).astype(np.float32)])
    assert np.array_equal(store.read_samples(run_id), expected)


def test_duration_is_the_t_of_the_last_row(store: Store) -> None:
    run_id = new_run(store, rate_hz=200.0)
    store.append_samples(run_id, 0, pattern(0, 1))
    assert store.get_run(run_id)["duration_s"] == 0.0  # type: ignore[index]
    store.append_samples(run_id, 1, pattern(1, 600))
    assert store.get_run(run_id)["duration_s"] == 3.0  # type: ignore[index]
    assert store.sample_count(run_id) == 601


def test_read_samples_across_chunks(store: Store) -> None:
    run_id = new_run(store)
    sizes = [37, 100, 1, 500, 62]
    first = 0
    for n in sizes:
        store.append_samples(run_id, first, pattern(first, n))
        first += n
    everything = pattern(0, first)
    assert np.array_equal(store.read_samples(run_id), everything)
    for start, stop in [(0, 1), (36, 38), (137, 138), (100, 650), (699, 700), (5, 10_000)]:
        got = store.read_samples(run_id, start, stop)
        assert np.array_equal(got, everything[start:stop]), (start, stop)
        assert got.dtype == np.float64 and got.flags.writeable
    assert store.read_samples(run_id, 700).shape == (0, WIDTH)
    assert store.read_samples(run_id, 10, 5).shape == (0, WIDTH)
    with pytest.raises(ValueError, match="start"):
        store.read_samples(run_id, -1)


def test_nan_and_every_other_bit_pattern_survive(store: Store) -> None:
    data = pattern(0, 40)
    data[3, 4], data[9, 0], data[20, 2], data[29, 5], data[30, 16] = (
        np.nan, np.inf, -0.0, 5e-324, -np.inf,
    )  # fmt: skip
    data[:, COLUMNS.index("zsusp_ref")] = np.nan  # unused reference: NaN throughout
    run_id = new_run(store)
    store.append_samples(run_id, 0, data[:25])
    store.append_samples(run_id, 25, data[25:])
    assert np.array_equal(store.read_samples(run_id).view(np.uint64), data.view(np.uint64))


def test_csv_is_the_one_trace_format(store: Store) -> None:
    data = pattern(0, 700) * 10.0 ** np.random.default_rng(2).integers(-300, 300, (700, 1))
    data[3, 4], data[200, 0], data[400, 2] = np.nan, -0.0, 5e-324
    run_id = new_run(store)
    first = 0
    for n in (37, 100, 1, 500, 62):
        store.append_samples(run_id, first, data[first : first + n])
        first += n
    reference = io.StringIO()
    tracecsv.write_trace_csv(reference, data)
    for chunk_rows in (1, 7, 100, 138, 8192):
        pieces = list(store.iter_csv(run_id, chunk_rows))
        assert "".join(pieces) == reference.getvalue(), chunk_rows
        assert pieces[0] == tracecsv.header_line()
        # whole stored chunks, about chunk_rows a piece: never the whole run at once
        assert max(piece.count("\n") for piece in pieces[1:]) < chunk_rows + 500
    with pytest.raises(ValueError, match="chunk_rows"):
        store.iter_csv(run_id, 0)
    empty = new_run(store)
    assert csv_text(store, empty) == tracecsv.header_line()


def test_download_equals_simulate_out(store: Store, tmp_path: Path) -> None:
    """The server's CSV of a live run, appended in 0.5 s chunks, is `simulate --out`'s file."""
    name = "bump-lqr-actuator"  # the coil, sensor noise and the filter: every column moves
    out = tmp_path / "trace.csv"
    assert main(["simulate", "--preset", name, "--out", str(out)]) == 0
    scenario = scenario_from_mapping(preset(name))
    simulator = Simulator(scenario)
    run_id = store.create_run(name, preset(name), PARAMETERS, COLUMNS,
                              scenario.control_rate_hz, "fast")  # fmt: skip
    chunk = round(0.5 * scenario.control_rate_hz)
    while not simulator.done:
        rows = simulator.advance(chunk)
        store.append_samples(run_id, store.sample_count(run_id), rows)
    assert store.sample_count(run_id) == scenario.ticks
    assert csv_text(store, run_id).encode() == out.read_bytes()


# --- concurrency ------------------------------------------------------------------------


def test_csv_streams_the_rows_recorded_when_asked(store: Store) -> None:
    run_id = new_run(store)
    store.append_samples(run_id, 0, pattern(0, 300))
    pieces = store.iter_csv(run_id, chunk_rows=100)
    store.append_samples(run_id, 300, pattern(300, 300))  # after the request: not in it
    first = next(pieces)
    store.append_samples(run_id, 600, pattern(600, 300))  # while streaming: not in it
    assert np.array_equal(parse(first + "".join(pieces)), pattern(0, 300))
    assert np.array_equal(parse(csv_text(store, run_id)), pattern(0, 900))


def test_readers_see_whole_chunks_while_a_thread_appends(store: Store) -> None:
    run_id = new_run(store)
    store.mark_running(run_id)
    chunk, chunks = 20, 150
    failures: list[BaseException] = []

    def write() -> None:
        try:
            for i in range(chunks):
                store.append_samples(run_id, i * chunk, pattern(i * chunk, chunk))
                time.sleep(0.001)
        except BaseException as exc:  # reported by the main thread
            failures.append(exc)

    writer = threading.Thread(target=write)
    writer.start()
    seen: list[int] = []
    try:
        while writer.is_alive():
            rows = parse(csv_text(store, run_id, chunk_rows=120))
            seen.append(len(rows))
            assert len(rows) % chunk == 0
            assert np.array_equal(rows, pattern(0, len(rows)))
            part = store.read_samples(run_id, 0)
            assert len(part) % chunk == 0 and np.array_equal(part, pattern(0, len(part)))
    finally:
        writer.join()
    assert not failures
    assert seen == sorted(seen)
    assert any(0 < n < chunk * chunks for n in seen), seen  # some reads overlapped the writer
    assert store.sample_count(run_id) == chunk * chunks


def _append_until_killed(folder: str, committed: Any, chunk: int) -> None:
    """The child: a run that appends its pattern chunk after chunk; after each commit
    ``committed`` holds the number of chunks stored."""
    store = Store(folder)
    run_id = new_run(store, "killed")
    store.mark_running(run_id)
    store.add_event(run_id, {"index": 0, "t": 0.0, "kind": "gain_change", "kp": 0.4})
    for i in range(20_000):  # bounded, should the parent never kill it
        store.append_samples(run_id, i * chunk, pattern(i * chunk, chunk))
        committed.value = i + 1


def test_a_killed_writer_loses_nothing_it_committed(tmp_path: Path) -> None:
    chunk, wanted = 50, 40
    context = multiprocessing.get_context("spawn")
    committed = context.Value("q", 0)
    child = context.Process(target=_append_until_killed, args=(str(tmp_path), committed, chunk))
    child.start()
    try:
        wait_until(lambda: committed.value >= wanted or not child.is_alive(),
                   "the child appends", 30.0, poll_s=0.001)
        assert committed.value >= wanted, "the child did not get going"
    finally:
        if child.pid is not None:
            os.kill(child.pid, signal.SIGKILL)  # mid-stream: it is appending as fast as it can
        child.join(timeout=10.0)
    assert child.exitcode == -signal.SIGKILL
    reported = committed.value  # the child stores at most one more chunk than it reports

    with Store(tmp_path) as store:
        assert store.recovered == 1
        (run,) = store.list_runs()
        full = store.get_run(run["id"])
        assert full is not None
        assert full["status"] == "interrupted" and full["error"] == INTERRUPTED
        assert full["events"] == [{"index": 0, "t": 0.0, "kind": "gain_change", "kp": 0.4}]
        n = store.sample_count(run["id"])
        assert n in (reported * chunk, (reported + 1) * chunk), (n, reported)
        assert full["duration_s"] == (n - 1) / 1000.0
        assert np.array_equal(store.read_samples(run["id"]), pattern(0, n))
        assert np.array_equal(parse(csv_text(store, run["id"])), pattern(0, n))
    with Store(tmp_path) as store:
        assert store.recovered == 0  # only once


def test_open_marks_running_and_queued_runs_interrupted(tmp_path: Path) -> None:
    with Store(tmp_path) as store:
        queued = new_run(store)
        running = new_run(store)
        store.mark_running(running)
        store.append_samples(running, 0, pattern(0, 500))
        done = new_run(store)
        store.finish(done, "estopped", None, "force limit")
    with Store(tmp_path) as store:
        assert store.recovered == 2
        statuses = {r["id"]: r["status"] for r in store.list_runs()}
        assert statuses == {queued: "interrupted", running: "interrupted", done: "estopped"}
        assert store.get_run(done)["error"] == "force limit"  # type: ignore[index]
        assert store.get_run(running)["error"] == INTERRUPTED  # type: ignore[index]
        assert np.array_equal(store.read_samples(running), pattern(0, 500))


def test_probe_needs_room_and_leaves_nothing(store: Store) -> None:
    run_id = new_run(store)
    before = store.list_runs()
    store.probe(200_000)
    assert sorted(p.name for p in store.folder.iterdir() if p.name == PROBE_FILE) == []
    store.limit_size(store.size_bytes() + 16_384)  # room for 4 pages
    with pytest.raises(sqlite3.OperationalError, match="database or disk is full"):
        store.probe(200_000)
    with pytest.raises(sqlite3.OperationalError, match="database or disk is full"):
        store.append_samples(run_id, 0, pattern(0, 2000))
    store.limit_size(1 << 30)
    store.probe(200_000)
    assert store.list_runs() == before  # the probe's rows were rolled back
    assert store.sample_count(run_id) == 0
    store.append_samples(run_id, 0, pattern(0, 2000))  # the refused write left no trace
    np.testing.assert_array_equal(store.read_samples(run_id), pattern(0, 2000))


# --- tripped, and databases written before it ---------------------------------------------

_V1_RUNS = """CREATE TABLE runs (
    id INTEGER PRIMARY KEY AUTOINCREMENT, name TEXT NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('queued', 'running', 'finished', 'stopped',
                                           'estopped', 'failed', 'interrupted')),
    error TEXT, created_at TEXT NOT NULL, started_at TEXT, ended_at TEXT,
    n_samples INTEGER NOT NULL DEFAULT 0, duration_s REAL NOT NULL DEFAULT 0.0,
    scenario TEXT NOT NULL, parameters TEXT NOT NULL, metrics TEXT, columns TEXT NOT NULL,
    rate_hz REAL NOT NULL, pace TEXT NOT NULL)"""


def _version_1_database(folder: Path) -> None:
    """A database as the first schema wrote it: a run a limit trip ended ("estopped" with a
    trip event and samples), a run left running by a crash; the id counter at 5."""
    folder.mkdir(parents=True)
    db = sqlite3.connect(folder / DATABASE)
    try:
        db.execute("PRAGMA journal_mode = WAL")
        db.execute(_V1_RUNS)
        for statement in storeschema.TABLES[1:]:
            db.execute(statement)
        columns = json.dumps(list(COLUMNS))
        for run_id, status in ((4, "estopped"), (5, "running")):
            db.execute(
                "INSERT INTO runs (id, name, status, created_at, n_samples, scenario, "
                "parameters, columns, rate_hz, pace) VALUES (?, 'old', ?, 'then', 2, '{}', "
                "'{}', ?, 1000, 'fast')", (run_id, status, columns))
            db.execute("INSERT INTO samples VALUES (?, 0, 2, ?)",
                       (run_id, pattern(0, 2).astype("<f8").tobytes()))
        db.execute("""INSERT INTO events VALUES (4, 0, 1, 0.001, 'trip', '{"limit": "travel"}')""")
        db.execute("PRAGMA user_version = 1")
        db.commit()
    finally:
        db.close()


def test_a_version_1_database_is_migrated_with_every_row(tmp_path: Path) -> None:
    _version_1_database(tmp_path / "data")
    with Store(tmp_path / "data") as store:
        assert store.recovered == 1  # run 5, left running
        old = store.get_run(4)
        assert old is not None and old["status"] == "estopped"  # readable as it was stored
        assert old["events"] == [{"index": 1, "t": 0.001, "kind": "trip", "limit": "travel"}]
        np.testing.assert_array_equal(store.read_samples(4), pattern(0, 2))
        assert store.get_run(5)["status"] == "interrupted"  # type: ignore[index]
        new = new_run(store)
        assert new == 6  # ids are never reused, also across the migration
        store.mark_running(new)
        store.finish(new, "tripped")  # the new status is allowed now
        assert store.get_run(new)["status"] == "tripped"  # type: ignore[index]
        db = store._writer
        assert db is not None
        assert db.execute("PRAGMA user_version").fetchone()[0] == storeschema.SCHEMA_VERSION
        assert db.execute("PRAGMA foreign_keys").fetchone()[0] == 1
        with pytest.raises(sqlite3.IntegrityError), store._write() as tx:  # still checked
            tx.execute("UPDATE runs SET status = 'done' WHERE id = 4")


def test_a_newer_database_is_refused(tmp_path: Path) -> None:
    (tmp_path / "data").mkdir()
    db = sqlite3.connect(tmp_path / "data" / DATABASE)
    db.execute(f"PRAGMA user_version = {storeschema.SCHEMA_VERSION + 1}")
    db.close()
    with pytest.raises(RuntimeError, match="newer than this quartercar's"):
        Store(tmp_path / "data")


def test_a_validated_scenario_is_stored_as_its_mapping(store: Store) -> None:
    scenario = scenario_from_mapping(SCENARIO)
    run_id = store.create_run("bump", scenario, PARAMETERS, COLUMNS, 1000.0, "fast")
    run = store.get_run(run_id)
    assert run is not None and run["scenario"] == json.loads(json.dumps(scenario.to_mapping()))
    assert run["scenario"]["duration_s"] == 3.0
