"""User presets: server.userpresets' files (atomic writes, the bounds) and the routes of
server/presetroutes.py through FastAPI's TestClient (PUT, GET, list, download, DELETE, the
name rules, the built-in clash, a full disk)."""

from __future__ import annotations

import errno
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from server import presetroutes, userpresets
from server.app import create_app
from server.settings import Settings
from server.userpresets import UserPresets
from sim.presets import preset

SCENARIO = {"name": "mine", "road": {"kind": "sine", "amplitude_m": 0.002, "frequency_hz": 3.0},
            "duration_s": 1.0}


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("data")


@pytest.fixture(scope="module")
def client(data: Path) -> Iterator[TestClient]:
    with TestClient(create_app(Settings(data=data, max_run_samples=100_000))) as c:
        yield c


def folder_files(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


# --- the files ------------------------------------------------------------------------------


def test_put_get_list_delete_on_files(tmp_path: Path) -> None:
    store = UserPresets(tmp_path / "presets")
    assert store.listing() == [] and store.get("a") is None
    assert store.put("b-1", "second", SCENARIO) is True
    assert store.put("a.x_y", "first", SCENARIO) is True
    assert store.put("a.x_y", "first, again", SCENARIO) is False
    assert [(r.name, r.description) for r in store.listing()] == [("a.x_y", "first, again"),
                                                                   ("b-1", "second")]
    doc = json.loads((tmp_path / "presets" / "b-1.json").read_text(encoding="utf-8"))
    assert doc == {"format": "quartercar-preset", "version": 1, "name": "b-1",
                   "description": "second", "scenario": SCENARIO}
    assert store.get("b-1") == doc
    assert store.delete("b-1") is True and store.delete("b-1") is False
    assert folder_files(tmp_path / "presets") == ["a.x_y.json"]


@pytest.mark.parametrize("name", ["", ".", "..", ".hidden", "a/b", "a b", "é", "x" * 101,
                                  "a\\b", "a:b"])
def test_names_that_cannot_be_a_preset(tmp_path: Path, name: str) -> None:
    store = UserPresets(tmp_path)
    assert userpresets.name_problem(name) is not None
    with pytest.raises(userpresets.BadNameError, match="1 to 100 characters"):
        store.put(name, "", SCENARIO)


def test_names_that_can() -> None:
    for name in ("a", "A-9", "x" * 100, "v1.2_final", "-", "_.."):
        assert userpresets.name_problem(name) is None, name


def test_a_failed_replace_leaves_the_old_file_and_no_temporary(tmp_path: Path,
                                                               monkeypatch: pytest.MonkeyPatch
                                                               ) -> None:
    store = UserPresets(tmp_path)
    store.put("p", "old", SCENARIO)
    before = (tmp_path / "p.json").read_bytes()

    def full(src: str, dst: str) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(userpresets.os, "replace", full)
    with pytest.raises(userpresets.NoSpaceError, match="disk is full"):
        store.put("p", "new", {**SCENARIO, "duration_s": 2.0})
    assert (tmp_path / "p.json").read_bytes() == before
    assert folder_files(tmp_path) == ["p.json"]


def test_a_failed_write_in_the_middle_leaves_the_old_file(tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch
                                                         ) -> None:
    store = UserPresets(tmp_path)
    store.put("p", "old", SCENARIO)
    before = (tmp_path / "p.json").read_bytes()

    def broken_fsync(fd: int) -> None:
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(userpresets.os, "fsync", broken_fsync)
    with pytest.raises(userpresets.CannotWriteError, match="Input/output error"):
        store.put("p", "new", SCENARIO)
    assert (tmp_path / "p.json").read_bytes() == before
    assert folder_files(tmp_path) == ["p.json"]


def test_the_bounds_on_count_and_size(tmp_path: Path) -> None:
    store = UserPresets(tmp_path, max_presets=3, max_bytes=2000)
    for name in ("a", "b", "c"):
        store.put(name, "", SCENARIO)
    with pytest.raises(userpresets.TooManyError, match="at most 3 user presets"):
        store.put("d", "", SCENARIO)
    store.put("c", "replacing one is allowed", SCENARIO)
    big = {**SCENARIO, "road": {"kind": "samples", "t_s": list(range(300)),
                                "zr_m": [0.0] * 300}}
    with pytest.raises(userpresets.TooLargeError, match="at most 2000"):
        store.put("c", "", big)
    assert store.get("c") is not None and store.get("c")["description"] != ""  # type: ignore[index]
    assert folder_files(tmp_path) == ["a.json", "b.json", "c.json"]


def test_a_listing_skips_files_that_are_not_presets(tmp_path: Path) -> None:
    store = UserPresets(tmp_path)
    store.put("ok", "fine", SCENARIO)
    (tmp_path / "broken.json").write_text("{not json", encoding="utf-8")
    (tmp_path / "other.json").write_text('{"format": "something else"}', encoding="utf-8")
    (tmp_path / ".p.123.tmp").write_text("{}", encoding="utf-8")  # a crash's leftover
    (tmp_path / "notes.txt").write_text("x", encoding="utf-8")
    assert [r.name for r in store.listing()] == ["ok"]


# --- the routes -----------------------------------------------------------------------------


def test_put_get_list_download_delete(client: TestClient, data: Path) -> None:
    r = client.put("/api/user-presets/my-sine", json={"description": "a 3 Hz sine",
                                                      "scenario": SCENARIO})
    assert r.status_code == 201, r.text
    assert r.json()["name"] == "my-sine" and r.json()["created"] is True
    assert r.json()["saved_at"].endswith("Z")
    r = client.put("/api/user-presets/my-sine", json={"scenario": SCENARIO})
    assert r.status_code == 200 and r.json()["created"] is False
    listed = client.get("/api/user-presets").json()
    assert [(p["name"], p["description"]) for p in listed] == [("my-sine", "")]
    doc = client.get("/api/user-presets/my-sine").json()
    assert doc == {"format": "quartercar-preset", "version": 1, "name": "my-sine",
                   "description": "", "scenario": SCENARIO}
    r = client.get("/api/user-presets/my-sine?download=1")
    assert r.headers["content-disposition"].startswith('attachment; filename="my-sine.json"')
    assert r.json() == doc
    assert (data / "presets" / "my-sine.json").is_file()
    assert client.delete("/api/user-presets/my-sine").status_code == 204
    r = client.delete("/api/user-presets/my-sine")
    assert r.status_code == 404 and r.json()["detail"] == "user preset 'my-sine' not found"
    assert client.get("/api/user-presets/my-sine").status_code == 404
    assert client.get("/api/user-presets").json() == []


@pytest.mark.parametrize("name", ["..", ".env", "a%20b", "x" * 101, "%C3%A9"])
def test_a_bad_name_is_422_naming_it(client: TestClient, name: str) -> None:
    for r in (client.put(f"/api/user-presets/{name}", json={"scenario": SCENARIO}),
              client.get(f"/api/user-presets/{name}"), client.delete(f"/api/user-presets/{name}")):
        if name == "..":  # the client resolves the dot segment: /api/user-presets/.. is /api/
            assert r.status_code in (404, 405)
            continue
        assert r.status_code == 422, (name, r.text)
        (d,) = r.json()["detail"]
        assert d["loc"] == ["path", "name"] and "1 to 100 characters" in d["msg"]


def test_a_built_in_name_is_409(client: TestClient) -> None:
    r = client.put("/api/user-presets/bump-passive", json={"scenario": preset("bump-passive")})
    assert r.status_code == 409
    assert "built-in preset" in r.json()["detail"]


def test_the_scenario_is_validated_as_a_runs(client: TestClient) -> None:
    bad = {**SCENARIO, "road": {"kind": "sine", "amplitude_m": 0.002, "frequency_hz": 2000}}
    r = client.put("/api/user-presets/x", json={"scenario": bad})
    assert r.status_code == 422
    (d,) = r.json()["detail"]
    assert d["loc"] == ["body", "scenario", "road", "frequency_hz"]
    assert d["msg"] == "scenario.road.frequency_hz: must be > 0 and <= 500, got 2000"
    r = client.put("/api/user-presets/x", json={"scenario": {**SCENARIO, "duration_s": 500}})
    assert r.status_code == 422 and "max_run_samples" in r.json()["detail"][0]["msg"]
    r = client.put("/api/user-presets/x", json={"description": "a\nb", "scenario": SCENARIO})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "description"]
    r = client.put("/api/user-presets/x", json={"scenario": SCENARIO, "colour": "red"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "colour"]
    r = client.put("/api/user-presets/x", json={"description": "no scenario"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "scenario"]
    assert client.get("/api/user-presets").json() == []


def test_a_full_disk_is_507_and_keeps_the_old_preset(client: TestClient, data: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    assert client.put("/api/user-presets/kept", json={"description": "old",
                                                      "scenario": SCENARIO}).status_code == 201

    def full(src: Any, dst: Any) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(userpresets.os, "replace", full)
    r = client.put("/api/user-presets/kept", json={"description": "new", "scenario": SCENARIO})
    assert r.status_code == 507
    assert "disk is full" in r.json()["detail"] and "old one" in r.json()["detail"]
    monkeypatch.setattr(userpresets.os, "replace", os.replace)
    assert client.get("/api/user-presets/kept").json()["description"] == "old"
    assert folder_files(data / "presets") == ["kept.json"]
    assert client.delete("/api/user-presets/kept").status_code == 204


def test_the_count_bound_is_507(client: TestClient, data: Path,
                                monkeypatch: pytest.MonkeyPatch) -> None:
    store = presetroutes._store(data / "presets")
    monkeypatch.setattr(store, "max_presets", 2)
    for name in ("one", "two"):
        assert client.put(f"/api/user-presets/{name}", json={"scenario": SCENARIO}
                          ).status_code == 201
    r = client.put("/api/user-presets/three", json={"scenario": SCENARIO})
    assert r.status_code == 507 and "at most 2 user presets" in r.json()["detail"]
    assert client.put("/api/user-presets/two", json={"scenario": SCENARIO}).status_code == 200
    for name in ("one", "two"):
        assert client.delete(f"/api/user-presets/{name}").status_code == 204


def test_the_routes_need_the_token(tmp_path: Path) -> None:
    """With an operator token every preview and user-preset route is 401 without it (the
    token is checked before anything else: no lifespan is needed to see that)."""
    token = "a-token-of-16-chars+"
    c = TestClient(create_app(Settings(data=tmp_path, token=token)))
    calls = [("GET", "/api/user-presets"), ("GET", "/api/user-presets/x"),
             ("PUT", "/api/user-presets/x"), ("DELETE", "/api/user-presets/x"),
             ("POST", "/api/preview")]
    for method, path in calls:
        r = c.request(method, path, json={"scenario": SCENARIO} if method in ("PUT", "POST")
                      else None)
        assert r.status_code == 401, (method, path, r.text)
    assert not (tmp_path / "presets").exists()
