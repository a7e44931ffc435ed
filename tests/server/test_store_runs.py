"""server/store.py, schema version 3: the runs an operator manages (docs/storage.md): the
migration from version 2, names and notes, deleting a run, the list's filters and pages."""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from server import storeschema
from server.store import DATABASE, RunIsLiveError, Store, UnknownRunError
from server.storevalues import gains_of, iso_utc
from sim.errors import ParameterError
from sim.presets import preset
from sim.scenario import scenario_from_mapping
from sim.simulator import COLUMNS

WIDTH = len(COLUMNS)
PARAMETERS = {"rig": [{"name": "sprung_mass_kg", "value": 7.088, "unit": "kg"}]}
LQR_COIL = {"name": "lqr", "controller": {"kind": "lqr", "weights": "ride-heavy"},
            "actuator": {"kind": "voice_coil",
                         "force_pid": {"kp": 0.4, "ki": 40.0, "kd": 0.0}}}


def pattern(first: int, n: int) -> np.ndarray:
    cells = np.arange(first * WIDTH, (first + n) * WIDTH, dtype=np.float64)
    return (cells / 7.0 - 1000.0).reshape(n, WIDTH)


def new_run(store: Store, name: str = "bump", scenario: dict[str, Any] | None = None) -> int:
    return store.create_run(name, scenario or {"controller": {"kind": "passive"}}, PARAMETERS,
                            COLUMNS, 1000.0, "fast")


@pytest.fixture
def store(tmp_path: Path) -> Iterator[Store]:
    with Store(tmp_path / "data") as opened:
        yield opened


# --- version 2 → 3 ----------------------------------------------------------------------

_V2_RUNS = """CREATE TABLE runs (
    id INTEGER PRIMARY KEY AUTOINCREMENT, name TEXT NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('queued', 'running', 'finished', 'stopped',
                                           'estopped', 'tripped', 'failed', 'interrupted')),
    error TEXT, created_at TEXT NOT NULL, started_at TEXT, ended_at TEXT,
    n_samples INTEGER NOT NULL DEFAULT 0, duration_s REAL NOT NULL DEFAULT 0.0,
    scenario TEXT NOT NULL, parameters TEXT NOT NULL, metrics TEXT, columns TEXT NOT NULL,
    rate_hz REAL NOT NULL, pace TEXT NOT NULL)"""
_V2_EVENTS = """CREATE TABLE events (
    run_id INTEGER NOT NULL REFERENCES runs (id) ON DELETE CASCADE, seq INTEGER NOT NULL,
    "index" INTEGER NOT NULL, t REAL NOT NULL, kind TEXT NOT NULL, data TEXT NOT NULL,
    PRIMARY KEY (run_id, seq))"""
_V2_SAMPLES = """CREATE TABLE samples (
    run_id INTEGER NOT NULL REFERENCES runs (id) ON DELETE CASCADE,
    first_index INTEGER NOT NULL, n_rows INTEGER NOT NULL CHECK (n_rows > 0),
    data BLOB NOT NULL, PRIMARY KEY (run_id, first_index))"""
_V2_SCENARIOS = {
    3: LQR_COIL,
    7: {"controller": {"kind": "skyhook", "c_sky_Nspm": 150.0}, "actuator": {"kind": "ideal"}},
    8: {"controller": {"kind": "position_pid", "gains": {"kp": 600.0, "ki": 3000.0,
                                                         "kd": 20.0}},
        "actuator": {"kind": "voice_coil", "force_pid": {"kp": 0.4, "ki": 40.0, "kd": 0.0}}},
    9: {},
}


def _version_2_database(folder: Path) -> None:
    """A database as version 2 wrote it: four ended runs (ids 3, 7, 8, 9; the counter at 12),
    each with two chunks of samples and two events."""
    folder.mkdir(parents=True)
    db = sqlite3.connect(folder / DATABASE)
    try:
        db.execute("PRAGMA journal_mode = WAL")
        for statement in (_V2_RUNS, _V2_EVENTS, _V2_SAMPLES):
            db.execute(statement)
        columns = json.dumps(list(COLUMNS))
        for run_id, scenario in _V2_SCENARIOS.items():
            db.execute(
                "INSERT INTO runs (id, name, status, created_at, n_samples, scenario, "
                "parameters, metrics, columns, rate_hz, pace) VALUES (?, ?, 'finished', "
                "'2026-01-02T03:04:05.678Z', 5, ?, '{}', '{\"rms_acc_s\": 1.5}', ?, 1000, 'fast')",
                (run_id, f"old-{run_id}", json.dumps(scenario), columns))
            db.execute("INSERT INTO samples VALUES (?, 0, 3, ?)",
                       (run_id, pattern(0, 3).astype("<f8").tobytes()))
            db.execute("INSERT INTO samples VALUES (?, 3, 2, ?)",
                       (run_id, pattern(3, 2).astype("<f8").tobytes()))
            db.execute("INSERT INTO events VALUES (?, 0, 1, 0.001, 'gain_change', "
                       "'{\"loop\": \"lqr\"}')", (run_id,))
            db.execute("INSERT INTO events VALUES (?, 1, 4, 0.004, 'finished', "
                       "'{\"error\": null}')", (run_id,))
        db.execute("UPDATE sqlite_sequence SET seq = 12 WHERE name = 'runs'")
        db.execute("PRAGMA user_version = 2")
        db.commit()
    finally:
        db.close()


def test_a_version_2_database_is_migrated_with_every_run_event_and_sample(
        tmp_path: Path) -> None:
    _version_2_database(tmp_path / "data")
    with Store(tmp_path / "data") as store:
        assert store.recovered == 0
        for run_id, scenario in _V2_SCENARIOS.items():
            run = store.get_run(run_id)
            assert run is not None
            assert (run["name"], run["status"], run["n_samples"]) == (
                f"old-{run_id}", "finished", 5)
            assert run["scenario"] == scenario and run["metrics"] == {"rms_acc_s": 1.5}
            assert run["created_at"] == "2026-01-02T03:04:05.678Z"
            assert run["events"] == [
                {"index": 1, "t": 0.001, "kind": "gain_change", "loop": "lqr"},
                {"index": 4, "t": 0.004, "kind": "finished", "error": None}]
            np.testing.assert_array_equal(store.read_samples(run_id), pattern(0, 5))
            assert run["notes"] == ""
        kinds = {r["id"]: (r["controller"], r["gains"]) for r in store.list_runs()}
        assert kinds == {
            3: ("lqr", {"force_pid": {"kp": 0.4, "ki": 40.0, "kd": 0.0},
                        "lqr": {"weights": "ride-heavy"}}),
            7: ("skyhook", {"skyhook": {"c_sky_Nspm": 150.0}}),
            8: ("position_pid", {"position_pid": {"kp": 600.0, "ki": 3000.0, "kd": 20.0}}),
            9: ("", {}),
        }
        assert store.count_runs(controller="lqr") == 1
        assert new_run(store) == 13  # ids are never reused across the migration
        db = store._writer
        assert db is not None
        assert db.execute("PRAGMA user_version").fetchone()[0] == 3 == storeschema.SCHEMA_VERSION
        indexes = {row[0] for row in db.execute(
            "SELECT name FROM sqlite_master WHERE type = 'index' AND tbl_name = 'runs'")}
        assert {"runs_by_status", "runs_by_controller", "runs_by_created"} <= indexes
        plan = " ".join(str(row) for row in db.execute(
            "EXPLAIN QUERY PLAN SELECT id FROM runs WHERE controller = 'lqr' ORDER BY id DESC"))
        assert "runs_by_controller" in plan


def test_a_new_and_a_migrated_database_have_the_same_tables(tmp_path: Path) -> None:
    _version_2_database(tmp_path / "old")
    Store(tmp_path / "old").close()
    Store(tmp_path / "new").close()

    def schema(folder: Path) -> list[Any]:
        db = sqlite3.connect(folder / DATABASE)
        try:
            return [[tuple(column) for column in db.execute(f"PRAGMA table_info({name})")]
                    for name in ("runs", "events", "samples")]
        finally:
            db.close()

    assert schema(tmp_path / "old") == schema(tmp_path / "new")


def test_a_failing_migration_leaves_version_2_as_it_was(tmp_path: Path) -> None:
    _version_2_database(tmp_path / "data")
    db = sqlite3.connect(tmp_path / "data" / DATABASE)
    db.execute("CREATE INDEX runs_by_created ON runs (name)")  # the migration's name, taken
    db.commit()
    db.close()
    with pytest.raises(sqlite3.OperationalError, match="already exists"):
        Store(tmp_path / "data")
    db = sqlite3.connect(tmp_path / "data" / DATABASE)
    try:
        assert db.execute("PRAGMA user_version").fetchone()[0] == 2
        assert "notes" not in [row[1] for row in db.execute("PRAGMA table_info(runs)")]
        assert db.execute("SELECT COUNT(*) FROM samples").fetchone()[0] == 8
    finally:
        db.close()


# --- the summary of a run's gains -------------------------------------------------------


def test_gains_of_a_scenario() -> None:
    assert gains_of(LQR_COIL) == {"force_pid": {"kp": 0.4, "ki": 40.0, "kd": 0.0},
                                  "lqr": {"weights": "ride-heavy"}}
    assert gains_of({"controller": {"kind": "lqr", "K": [1, 2, 3, 4]}}) == {
        "lqr": {"K": [1, 2, 3, 4]}}
    assert gains_of({"controller": {"kind": "passive"}, "actuator": {"kind": "ideal"}}) == {}
    open_loop = {"controller": {"kind": "open_loop", "voltage": {"kind": "sine"}},
                 "actuator": {"kind": "voice_coil", "force_pid": {"kp": 1.0}}}
    assert gains_of(open_loop) == {}  # the voltage is driven directly: no force loop acts
    assert gains_of({"controller": "lqr"}) == {}


def test_a_new_run_records_its_controller_and_gains(store: Store) -> None:
    scenario = scenario_from_mapping(preset("bump-lqr-actuator"))
    run_id = store.create_run("b", scenario, PARAMETERS, COLUMNS, 1000.0, "fast")
    run = store.get_run(run_id)
    assert run is not None and run["controller"] == "lqr"
    assert run["gains"] == {"force_pid": {"kp": 0.4, "ki": 40.0, "kd": 0.0,
                                          "derivative_filter_hz": 100.0},
                            "lqr": {"weights": "ride-moderate"}}


# --- names, notes, deleting ---------------------------------------------------------------


def test_rename_and_notes_of_any_run(store: Store) -> None:
    live, other = new_run(store, "a"), new_run(store, "b")
    store.mark_running(live)
    store.rename(live, "bump, take 2 · µ")
    store.set_notes(live, "line one\nline two\tand a tab")
    store.annotate(live, notes="")
    store.annotate(live, name="x" * 200, notes="y" * 10000)
    run, untouched = store.get_run(live), store.get_run(other)
    assert run is not None and untouched is not None
    assert (run["name"], run["notes"], run["status"]) == ("x" * 200, "y" * 10000, "running")
    assert (untouched["name"], untouched["notes"]) == ("b", "")


@pytest.mark.parametrize(("change", "field"), [
    ({"name": ""}, "name"), ({"name": "x" * 201}, "name"), ({"name": "a\nb"}, "name"),
    ({"name": 3}, "name"), ({"notes": "n" * 10001}, "notes"), ({"notes": "a\x00b"}, "notes"),
    ({"notes": "\ud800"}, "notes"), ({"notes": None, "name": None}, None),
])
def test_bad_names_and_notes_are_refused(store: Store, change: dict[str, Any],
                                         field: str | None) -> None:
    run_id = new_run(store, "keep")
    if field is None:  # nothing to change: nothing changes
        store.annotate(run_id, **change)
    else:
        with pytest.raises(ParameterError) as refused:
            store.annotate(run_id, **change)
        assert refused.value.field == field
    run = store.get_run(run_id)
    assert run is not None and (run["name"], run["notes"]) == ("keep", "")


def test_editing_an_unknown_run_is_refused(store: Store) -> None:
    with pytest.raises(UnknownRunError):
        store.rename(99, "x")
    with pytest.raises(UnknownRunError):
        store.delete_run(99)


def _counts(store: Store) -> dict[str, int]:
    db = store._writer
    assert db is not None
    return {table: int(db.execute(f"SELECT COUNT(*) FROM {table}").fetchone()[0])
            for table in ("runs", "events", "samples")}


def test_delete_removes_the_run_its_events_and_samples_and_nothing_else(store: Store) -> None:
    ids = [new_run(store, f"r{i}") for i in range(3)]
    for run_id in ids:
        store.mark_running(run_id)
        store.append_samples(run_id, 0, pattern(0, 4))
        store.append_samples(run_id, 4, pattern(4, 3))
        store.add_event(run_id, {"index": 2, "t": 0.002, "kind": "gain_change", "loop": "lqr"})
        store.finish(run_id, "finished", {"rms_acc_s": 1.0})
    assert _counts(store) == {"runs": 3, "events": 3, "samples": 6}
    store.delete_run(ids[1])
    assert store.get_run(ids[1]) is None and store.sample_count(ids[1]) == 0
    assert _counts(store) == {"runs": 2, "events": 2, "samples": 4}
    for run_id in (ids[0], ids[2]):
        run = store.get_run(run_id)
        assert run is not None and len(run["events"]) == 1
        np.testing.assert_array_equal(store.read_samples(run_id), pattern(0, 7))
    assert [r["id"] for r in store.list_runs()] == [ids[2], ids[0]]
    assert new_run(store) == ids[2] + 1  # a deleted run's id is not given again
    with pytest.raises(UnknownRunError):
        store.delete_run(ids[1])


def test_a_live_run_cannot_be_deleted(store: Store) -> None:
    queued = new_run(store, "queued")
    with pytest.raises(RunIsLiveError, match="is queued"):
        store.delete_run(queued)
    store.mark_running(queued)
    store.append_samples(queued, 0, pattern(0, 2))
    with pytest.raises(RunIsLiveError, match="is running"):
        store.delete_run(queued)
    assert store.sample_count(queued) == 2 and store.get_run(queued) is not None
    store.finish(queued, "stopped")
    store.delete_run(queued)
    assert store.get_run(queued) is None


def test_delete_checks_that_foreign_keys_are_on(store: Store) -> None:
    run_id = new_run(store)
    store.finish(run_id, "failed", error="x")
    db = store._writer
    assert db is not None
    db.execute("PRAGMA foreign_keys = OFF")
    with pytest.raises(RuntimeError, match="foreign keys are off"):
        store.delete_run(run_id)
    db.execute("PRAGMA foreign_keys = ON")
    assert store.get_run(run_id) is not None


# --- filters and pages -----------------------------------------------------------------

CONTROLLERS = ("passive", "lqr", "skyhook", "position_pid", "force_pid")
ENDS = ("finished", "stopped", "failed", "tripped", "estopped")


@pytest.fixture(scope="module")
def shelf(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Store]:
    """One store for the read-only tests of the 250 runs (made once: 750 synced writes)."""
    with Store(tmp_path_factory.mktemp("many")) as opened:
        yield opened


@pytest.fixture(scope="module")
def made(shelf: Store) -> list[dict[str, Any]]:
    """250 runs: run i is named "Bump-i" when i % 3 == 0, else "sine-i"; controller
    CONTROLLERS[i % 5]; status ENDS[i % 4] (the last ones queued and running); created on
    day 1 + i // 10 of 2026-03 (set by hand). Returned oldest first as {id, name, …}."""
    store = shelf
    made = []
    for i in range(250):
        name = f"Bump-{i}" if i % 3 == 0 else f"sine-{i}"
        kind = CONTROLLERS[i % 5]
        run_id = new_run(store, name, {"controller": {"kind": kind}})
        status = "queued" if i == 249 else "running" if i == 248 else ENDS[i % 4]
        if status != "queued":
            store.mark_running(run_id)
        if status not in ("queued", "running"):
            store.finish(run_id, status)
        created = f"2026-03-{1 + i // 10:02d}T12:00:00.000Z"
        with store._write() as db:
            db.execute("UPDATE runs SET created_at = ? WHERE id = ?", (created, run_id))
        made.append({"id": run_id, "name": name, "controller": kind, "status": status,
                     "created_at": created})
    return made


@pytest.fixture
def many(shelf: Store, made: list[dict[str, Any]]) -> list[dict[str, Any]]:
    assert shelf.count_runs() == 250  # untouched by the tests before
    return made


def _pages(store: Store, size: int, **filters: Any) -> list[list[int]]:
    pages: list[list[int]] = []
    offset = 0
    while True:
        page = [r["id"] for r in store.list_runs(limit=size, offset=offset, **filters)]
        if not page:
            return pages
        pages.append(page)
        offset += size


@pytest.mark.parametrize("size", [1, 25, 100, 249, 250, 1000])
def test_pages_are_disjoint_newest_first_and_cover_all(shelf: Store, many: list[dict[str, Any]],
                                                       size: int) -> None:
    store = shelf
    pages = _pages(store, size)
    flat = [run_id for page in pages for run_id in page]
    assert flat == [r["id"] for r in reversed(many)]  # disjoint, complete, newest first
    assert len(pages) == -(-250 // size) and all(len(p) == size for p in pages[:-1])
    assert store.count_runs() == 250


@pytest.mark.parametrize("filters", [
    {"status": "finished"}, {"status": "running"}, {"status": "interrupted"},
    {"controller": "lqr"}, {"controller": "open_loop"}, {"name": "bump"}, {"name": "BUMP-1"},
    {"name": "sine-24"}, {"name": "-"}, {"since": "2026-03-10"}, {"until": "2026-03-10"},
    {"since": "2026-03-05T12:00:00Z", "until": "2026-03-06T12:00:00.000Z"},
    {"since": "2026-03-05T13:00:00+01:00", "until": "2026-03-05T12:00:00.001"},
    {"name": "bump", "status": "stopped", "controller": "skyhook", "since": "2026-03-12"},
])
def test_filters_and_counts(shelf: Store, many: list[dict[str, Any]],
                            filters: dict[str, Any]) -> None:
    store = shelf
    def matches(run: dict[str, Any]) -> bool:
        name = filters.get("name")
        since, until = filters.get("since"), filters.get("until")
        return ((name is None or name.casefold() in run["name"].casefold())
                and filters.get("status", run["status"]) == run["status"]
                and filters.get("controller", run["controller"]) == run["controller"]
                and (since is None or run["created_at"] >= iso_utc(since))
                and (until is None or run["created_at"] < iso_utc(until)))

    expected = [r["id"] for r in reversed(many) if matches(r)]
    assert store.count_runs(**filters) == len(expected)
    pages = _pages(store, 7, **filters)
    assert [run_id for page in pages for run_id in page] == expected
    for row in store.list_runs(limit=1000, **filters):
        assert matches({**row, "created_at": row["created_at"]})


def test_the_hand_counted_filters(shelf: Store, many: list[dict[str, Any]]) -> None:
    store = shelf
    # counted by hand from the construction, not by the predicate above
    assert store.count_runs(name="bump") == 84  # i % 3 == 0 for i in 0 … 249
    assert store.count_runs(name="BUMP-24") == 5  # 24, 240, 243, 246, 249
    assert store.count_runs(controller="lqr") == 50  # i % 5 == 1
    assert store.count_runs(status="running") == 1 and store.count_runs(status="queued") == 1
    assert store.count_runs(since="2026-03-25") == 10  # i = 240 … 249, day 25
    assert store.count_runs(until="2026-03-02") == 10  # i = 0 … 9, day 1
    assert store.count_runs(since="2026-03-25T12:00:00.001Z") == 0
    newest = store.list_runs(limit=2, offset=0, name="bump", controller="lqr")
    # i % 3 == 0 and i % 5 == 1: i = 6, 21, 36, …, 246 (i ≡ 6 mod 15)
    assert [r["name"] for r in newest] == ["Bump-246", "Bump-231"]
    assert store.count_runs(name="bump", controller="lqr") == 17


@pytest.mark.parametrize(("filters", "field"), [
    ({"status": "done"}, "status"), ({"controller": "pid"}, "controller"),
    ({"since": "yesterday"}, "since"), ({"until": "2026-13-01"}, "until"),
    ({"offset": -1}, "offset"),
])
def test_bad_filters_name_their_field(store: Store, filters: dict[str, Any],
                                      field: str) -> None:
    with pytest.raises(ParameterError) as refused:
        store.list_runs(**filters)
    assert refused.value.field == field
