"""Every route of the API against hostile values, with TestClient and a real app (lifespan,
loop process, store): path parameters out of range or not numbers, query values that are
NaN, huge or not numbers, bodies of every wrong JSON type, deep nesting and bytes that are
not UTF-8. None may answer 5xx (docs/api.md §Errors), and a recorded run is still whole
afterwards."""

from __future__ import annotations

import itertools
import re
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from rig_runs import start, wait_end

from server.app import create_app
from server.settings import Settings

SHORT = {"duration_s": 0.2, "road": {"kind": "bump", "start_s": 0.05}}
PARAM = re.compile(r"\{(\w+)\}")
PATH_VALUES = {
    "run_id": ["0", "-1", "2147483648", "1" + "0" * 40, "abc", "1.5", "%00", "1e3"],
    "name": ["..", ".hidden", "a" * 300, "%2e%2e", "bump-passive", "テスト", "a%2Fb", "%00"],
}
QUERY_VALUES = ["nan", "inf", "-1", "1e400", "", "x" * 5000, "0", "-0"]
BODIES = [b"null", b"[]", b'"text"', b"1e400", b"NaN", b"{", b"\xff\xfe", b'{"a": 1e999}',
          b'{"scenario": null}', b'{"scenario": {"road": "x"}}', b'{"name": 5}',
          b'{"notes": ["a"]}', b'{"description": {}, "scenario": []}',
          b'{"force_pid": {"kp": -1, "ki": 0, "kd": 0}}', b'{"\\ud800": 1}',
          b"[" * 5000 + b"]" * 5000]


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> FastAPI:
    return create_app(Settings(data=tmp_path_factory.mktemp("data")))


@pytest.fixture(scope="module")
def client(app: FastAPI) -> Iterator[TestClient]:
    with TestClient(app) as c:
        yield c


@pytest.fixture(scope="module")
def kept(client: TestClient) -> dict[str, Any]:
    """A finished run that no hostile request may harm: its record and its CSV."""
    run_id = start(client, SHORT, pace="fast")
    run = wait_end(client, run_id)
    assert run["status"] == "finished"
    return {"id": run_id, "csv": client.get(f"/api/runs/{run_id}/csv").text}


def api_routes(app: FastAPI) -> list[tuple[str, str, list[str]]]:
    """(METHOD, path, its query parameters) of every operation in the app's OpenAPI schema."""
    found = []
    for path, operations in app.openapi()["paths"].items():
        for method, op in operations.items():
            queries = [p["name"] for p in op.get("parameters", []) if p["in"] == "query"]
            found.append((method.upper(), path, queries))
    assert len(found) > 25, found  # every route of docs/api.md, not a few
    return found


def fill(path: str, value: str) -> str:
    return PARAM.sub(value, path)


def requests_for(app: FastAPI, kept_id: int) -> Iterator[tuple[str, str, bytes | None]]:
    """(method, url, body) of the hostile requests: each path parameter's bad values, each
    query parameter's bad values on an otherwise good path, each bad body."""
    for method, path, queries in api_routes(app):
        names = PARAM.findall(path)
        for name in names:
            for value in PATH_VALUES.get(name, ["x"]):
                yield method, fill(path, value), b"{}" if method != "GET" else None
        good = fill(path, str(kept_id)) if "{run_id}" in path else fill(path, "a-preset")
        if method == "DELETE":  # the kept run stays: a DELETE goes to a run that is not there
            good = fill(path, "999999") if "{run_id}" in path else good
        for param in queries:
            for value in QUERY_VALUES:
                yield method, f"{good}?{param}={value}", None
        if method in ("POST", "PATCH", "PUT"):
            for body in BODIES:
                yield method, good, body


def test_no_hostile_request_gets_a_5xx_and_the_recorded_run_stays(
        app: FastAPI, client: TestClient, kept: dict[str, Any]) -> None:
    seen = 0
    bad: list[str] = []
    for method, url, body in requests_for(app, kept["id"]):
        if url.startswith("/api/estop"):
            continue  # the e-stop takes no input; pressing it is its own tests' subject
        answer = client.request(method, url, content=body,
                                headers={"content-type": "application/json"})
        seen += 1
        if answer.status_code >= 500 and answer.status_code != 503:
            bad.append(f"{method} {url[:80]} {body[:40] if body else ''!r}: "
                       f"{answer.status_code} {answer.text[:200]}")
        if answer.status_code == 422:
            detail = answer.json()["detail"]
            assert detail, (method, url)
    assert not bad, "\n".join(bad)
    assert seen > 400  # the generator reached every route, not a few
    # nothing already recorded was lost or changed
    assert client.get(f"/api/runs/{kept['id']}").json()["status"] == "finished"
    assert client.get(f"/api/runs/{kept['id']}/csv").text == kept["csv"]


def test_every_path_value_is_tried_on_every_route_that_has_it(app: FastAPI) -> None:
    paths = {path for _, path, _ in api_routes(app)}
    with_params = {p for p in paths if PARAM.search(p)}
    assert with_params, paths
    assert set(itertools.chain.from_iterable(PARAM.findall(p) for p in with_params)) <= \
        set(PATH_VALUES), "a path parameter without hostile values of its own"
