"""Managing runs over HTTP against a real `quartercar serve` (docs/api.md §Runs): the list's
pages, filters and X-Total-Count; PATCH (name, notes), DELETE, and the metadata sidecar of
the CSV with every column's unit and meaning."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx2 as httpx
import pytest
from live_server import Server
from rig_runs import start, wait_end, wait_status

from server.store import Store
from sim.columns import MEANINGS
from sim.presets import preset
from sim.simulator import COLUMNS, UNITS

PARAMETERS = {"rig": [{"name": "sprung_mass_kg", "value": 7.088, "unit": "kg"}]}
KINDS = ("passive", "lqr", "skyhook", "position_pid")
ENDS = ("finished", "stopped", "failed", "tripped", "estopped")
SEEDED = 250


def _seed(folder: Path) -> list[int]:
    """250 ended runs made through the Store before the server starts: run i is "seed-i",
    "Seed-Bump-i" when i % 4 == 0; controller KINDS[i % 4]; status ENDS[i % 5]."""
    ids = []
    with Store(folder) as store:
        for i in range(SEEDED):
            name = f"Seed-Bump-{i}" if i % 4 == 0 else f"seed-{i}"
            run_id = store.create_run(name, {"controller": {"kind": KINDS[i % 4]}}, PARAMETERS,
                                      COLUMNS, 1000.0, "fast")
            store.mark_running(run_id)
            store.finish(run_id, ENDS[i % 5])
            ids.append(run_id)
    return ids


@pytest.fixture(scope="module")
def seeded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Server, list[int]]]:
    data = tmp_path_factory.mktemp("data")
    ids = _seed(data)
    server = Server(data)
    server.start()
    try:
        yield server, ids
    finally:
        server.stop()


def delete(server: Server, path: str) -> httpx.Response:
    return httpx.delete(server.url + path, timeout=10.0)


def _all_pages(server: Server, size: int, **filters: Any) -> tuple[list[list[int]], set[int]]:
    pages: list[list[int]] = []
    totals: set[int] = set()
    offset = 0
    while True:
        r = server.get("/api/runs", params={"limit": size, "offset": offset, **filters})
        assert r.status_code == 200, r.text
        totals.add(int(r.headers["X-Total-Count"]))
        page = [row["id"] for row in r.json()]
        if not page:
            return pages, totals
        pages.append(page)
        offset += size


@pytest.mark.parametrize("size", [25, 50, 100])
def test_250_runs_page_through_http(seeded: tuple[Server, list[int]], size: int) -> None:
    server, ids = seeded
    pages, totals = _all_pages(server, size, name="seed")
    assert totals == {SEEDED}
    flat = [run_id for page in pages for run_id in page]
    assert flat == ids[::-1]  # newest first, every page disjoint, together all of them
    assert [len(p) for p in pages] == [size] * (SEEDED // size) + (
        [SEEDED % size] if SEEDED % size else [])
    first = server.get("/api/runs", params={"limit": 1}).json()[0]
    assert {"id", "name", "status", "created_at", "duration_s", "metrics", "notes",
            "controller", "gains"} <= set(first)


def test_filters_over_http(seeded: tuple[Server, list[int]]) -> None:
    server, ids = seeded
    by_status = server.get("/api/runs", params={"status": "tripped", "name": "seed",
                                                "limit": 1000})
    assert by_status.headers["X-Total-Count"] == "50"  # i % 5 == 3
    assert [r["id"] for r in by_status.json()] == [ids[i] for i in range(249, -1, -1)
                                                   if i % 5 == 3]
    bumps = server.get("/api/runs", params={"name": "BUMP", "controller": "passive"}).json()
    assert len(bumps) == 63 and all(r["name"].startswith("Seed-Bump-") for r in bumps)
    assert all(r["controller"] == "passive" for r in bumps)
    future = server.get("/api/runs", params={"since": "2999-01-01"})
    assert future.json() == [] and future.headers["X-Total-Count"] == "0"
    past = server.get("/api/runs", params={"until": "2000-01-01T00:00:00Z"})
    assert past.json() == [] and past.headers["X-Total-Count"] == "0"
    now = server.get("/api/runs", params={"since": "2000-01-01", "name": "seed"})
    assert now.headers["X-Total-Count"] == str(SEEDED)


@pytest.mark.parametrize(("query", "field", "says"), [
    ({"limit": 0}, "limit", "greater than or equal to 1"),
    ({"limit": 1001}, "limit", "less than or equal to 1000"),
    ({"offset": -1}, "offset", "greater than or equal to 0"),
    ({"status": "done"}, "status", "must be one of queued, running, finished"),
    ({"controller": "pid"}, "controller", "must be one of passive, lqr"),
    ({"since": "yesterday"}, "since", "ISO 8601"),
    ({"until": "2026-02-30"}, "until", "ISO 8601"),
])
def test_bad_list_queries_are_422_naming_the_field(seeded: tuple[Server, list[int]],
                                                   query: dict[str, Any], field: str,
                                                   says: str) -> None:
    server, _ = seeded
    r = server.get("/api/runs", params=query)
    assert r.status_code == 422, r.text
    (entry,) = r.json()["detail"]
    assert entry["loc"] == ["query", field] and says in entry["msg"]


def test_patch_renames_and_annotates(seeded: tuple[Server, list[int]]) -> None:
    server, ids = seeded
    run_id = ids[10]
    r = server.patch(f"/api/runs/{run_id}", {"name": "bump, take 2 · µ"})
    assert r.status_code == 200, r.text
    assert r.json()["name"] == "bump, take 2 · µ" and r.json()["notes"] == ""
    r = server.patch(f"/api/runs/{run_id}", {"notes": "tire at 2.1 bar\nsecond line"})
    assert r.status_code == 200 and r.json()["name"] == "bump, take 2 · µ"
    back = server.get(f"/api/runs/{run_id}").json()
    assert (back["name"], back["notes"]) == ("bump, take 2 · µ", "tire at 2.1 bar\nsecond line")
    listed = server.get("/api/runs", params={"name": "TAKE 2"}).json()
    assert [row["id"] for row in listed] == [run_id] and listed[0]["notes"].startswith("tire")
    csv = server.get(f"/api/runs/{run_id}/csv")
    assert "filename*=UTF-8''run-" in csv.headers["content-disposition"]


@pytest.mark.parametrize(("body", "loc"), [
    ({"name": ""}, ["body", "name"]), ({"name": "x" * 201}, ["body", "name"]),
    ({"name": "a\nb"}, ["body", "name"]), ({"notes": "n" * 10001}, ["body", "notes"]),
    ({"notes": "a\u0000b"}, ["body", "notes"]), ({"name": 5}, ["body", "name"]),
    ({"colour": "red"}, ["body", "colour"]), ({}, ["body", "name"]),
])
def test_bad_patches_are_422_naming_the_field(seeded: tuple[Server, list[int]],
                                              body: dict[str, Any], loc: list[str]) -> None:
    server, ids = seeded
    before = server.get(f"/api/runs/{ids[20]}").json()
    r = server.patch(f"/api/runs/{ids[20]}", body)
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == loc
    after = server.get(f"/api/runs/{ids[20]}").json()
    assert (after["name"], after["notes"]) == (before["name"], before["notes"])


def test_patch_and_delete_of_an_unknown_run_are_404(seeded: tuple[Server, list[int]]) -> None:
    server, _ = seeded
    assert server.patch("/api/runs/999999", {"name": "x"}).status_code == 404
    r = delete(server, "/api/runs/999999")
    assert r.status_code == 404 and r.json()["detail"] == "run 999999 not found"
    assert server.get("/api/runs/999999/metadata").status_code == 404
    assert delete(server, "/api/runs/zero").status_code == 422


def test_delete_removes_the_run(seeded: tuple[Server, list[int]]) -> None:
    server, ids = seeded
    run_id = ids[30]
    before = int(server.get("/api/runs").headers["X-Total-Count"])
    r = delete(server, f"/api/runs/{run_id}")
    assert r.status_code == 204 and r.content == b""
    assert server.get(f"/api/runs/{run_id}").status_code == 404
    assert server.get(f"/api/runs/{run_id}/csv").status_code == 404
    assert delete(server, f"/api/runs/{run_id}").status_code == 404
    assert int(server.get("/api/runs").headers["X-Total-Count"]) == before - 1
    assert server.get(f"/api/runs/{ids[31]}").status_code == 200  # the others stay


def test_a_live_run_is_renamed_but_not_deleted_and_its_metadata_tells_all(
        seeded: tuple[Server, list[int]]) -> None:
    server, _ = seeded
    scenario = {**preset("bump-lqr-actuator"), "duration_s": 30.0}
    run_id = start(server, scenario, pace="realtime")
    wait_status(server, run_id, {"running"})
    refused = delete(server, f"/api/runs/{run_id}")
    assert refused.status_code == 409
    assert refused.json()["detail"].startswith(f"run {run_id} is running: ")
    renamed = server.patch(f"/api/runs/{run_id}", {"name": "live one", "notes": "n"})
    assert renamed.status_code == 200 and renamed.json()["status"] == "running"
    gains = server.patch(f"/api/runs/{run_id}/gains",
                         {"force_pid": {"kp": 0.5, "ki": 40, "kd": 0}})
    assert gains.status_code == 200, gains.text
    assert server.post(f"/api/runs/{run_id}/stop").status_code == 200
    run = wait_end(server, run_id)
    assert run["status"] == "stopped" and run["name"] == "live one"

    r = server.get(f"/api/runs/{run_id}/metadata")
    assert r.status_code == 200 and r.headers["content-type"].startswith("application/json")
    assert r.headers["content-disposition"] == (
        f"attachment; filename=\"run-{run_id}-live one.json\"; "
        f"filename*=UTF-8''run-{run_id}-live%20one.json")
    meta = json.loads(r.text)
    assert (meta["format"], meta["format_version"]) == ("quartercar-run-metadata", 1)
    assert (meta["id"], meta["name"], meta["notes"], meta["status"]) == (
        run_id, "live one", "n", "stopped")
    assert meta["rate_hz"] == 1000.0 and meta["controller"] == "lqr"
    assert meta["gains"]["lqr"] == {"weights": "ride-moderate"}
    assert meta["scenario"] == run["scenario"] and meta["parameters"] == run["parameters"]
    assert meta["events"] == run["events"]
    assert [e["kind"] for e in meta["events"]] == ["gain_change", "stopped"]
    csv = server.get(f"/api/runs/{run_id}/csv")
    header = csv.text.split("\n", 1)[0].split(",")
    assert [c["name"] for c in meta["columns"]] == header == list(COLUMNS)
    for column in meta["columns"]:
        assert column["unit"] == UNITS[column["name"]] != ""
        assert column["meaning"] == MEANINGS[column["name"]] != ""
    assert meta["csv"]["file"] == f"run-{run_id}-live one.csv"
    assert f"filename*=UTF-8''run-{run_id}-live%20one.csv" in csv.headers["content-disposition"]
    assert meta["csv"]["rows"] == run["n_samples"] == csv.text.count("\n") - 1
    t_cells = [line.split(",", 1)[0] for line in csv.text.split("\n")[1:-1]]
    assert [float(c) for c in t_cells] == [k / 1000 for k in range(len(t_cells))]
    assert all(len(c.partition(".")[2]) <= 3 for c in t_cells)
    assert delete(server, f"/api/runs/{run_id}").status_code == 204  # ended: it may go now


def test_the_new_routes_need_the_token_and_refuse_a_foreign_page(tmp_path: Path) -> None:
    from fastapi.testclient import TestClient

    from server.app import create_app
    from server.settings import Settings

    token = "a-token-of-16-chars"
    run_id = _seed_one(tmp_path / "data")
    app = create_app(Settings(data=tmp_path / "data", token=token, allowed_hosts=[]))
    with TestClient(app, base_url="http://127.0.0.1:8000") as c:
        routes = [("PATCH", f"/api/runs/{run_id}", {"name": "x"}),
                  ("DELETE", f"/api/runs/{run_id}", None),
                  ("GET", f"/api/runs/{run_id}/metadata", None), ("GET", "/api/runs", None)]
        for method, path, body in routes:
            r = c.request(method, path, json=body)
            assert r.status_code == 401, (method, path, r.status_code)
        bearer = {"Authorization": f"Bearer {token}"}
        foreign = {**bearer, "Origin": "http://evil.example"}
        for method, path, body in routes[:2]:  # they change the store: not from another site
            r = c.request(method, path, json=body, headers=foreign)
            assert r.status_code == 403, (method, path, r.status_code)
        assert c.get(f"/api/runs/{run_id}/metadata", headers=bearer).status_code == 200
        assert c.patch(f"/api/runs/{run_id}", json={"notes": "ok"}, headers=bearer
                       ).json()["notes"] == "ok"
        assert c.delete(f"/api/runs/{run_id}", headers=bearer).status_code == 204


def _seed_one(folder: Path) -> int:
    with Store(folder) as store:
        run_id = store.create_run("one", {"controller": {"kind": "passive"}}, PARAMETERS,
                                  COLUMNS, 1000.0, "fast")
        store.finish(run_id, "failed", error="made by hand")
    return run_id
