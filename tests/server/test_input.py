"""Hostile input at the API's edge, with TestClient: Unicode run names download as CSV,
control characters in names, out-of-range integers and lone surrogates are 422 naming the
field, a 422 never echoes a huge input, and a token of any printable characters works both
ways (header and the page's percent-encoded cookie)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import quote, unquote

import pytest
from fastapi import HTTPException
from fastapi.testclient import TestClient
from hypothesis import given
from hypothesis import strategies as st
from rig_runs import wait_end

from server.app import create_app
from server.auth import token_ok, token_problem
from server.jsonbody import find_problem, loads
from server.settings import Settings
from server.tracecsv import attachment
from sim.errors import ParameterError
from sim.scenario import scenario_from_mapping
from sim.validate import SHOWN_CHARS, shown, text

SHORT = {"duration_s": 0.2, "road": {"kind": "bump", "start_s": 0.05}}
BIG_INT = "1" + "0" * 400


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    with TestClient(create_app(Settings(data=tmp_path_factory.mktemp("data")))) as c:
        yield c


def post_raw(client: TestClient, path: str, body: bytes, method: str = "POST") -> Any:
    return client.request(method, path, content=body,
                          headers={"content-type": "application/json"})


def filename_star(disposition: str) -> str:
    star = disposition.split("filename*=", 1)[1]
    assert star.startswith("UTF-8''")
    return unquote(star.removeprefix("UTF-8''"), errors="strict")


# ---- names


@pytest.mark.parametrize("name", ["🚗", "テスト", "bump «ε» — ß", 'quote"and\\back;semi,%41'])
def test_any_unicode_name_downloads_as_csv(client: TestClient, name: str) -> None:
    r = client.post("/api/runs", json={"scenario": {"name": name, **SHORT}, "pace": "fast"})
    assert r.status_code == 201, r.text
    run_id = r.json()["id"]
    assert wait_end(client, run_id)["name"] == name
    csv = client.get(f"/api/runs/{run_id}/csv")
    assert csv.status_code == 200
    disposition = csv.headers["content-disposition"]
    disposition.encode("ascii")  # a header value of printable ASCII only
    assert filename_star(disposition) == f"run-{run_id}-{name}.csv"
    fallback = disposition.split('filename="', 1)[1].split('"', 1)[0]
    assert fallback.startswith(f"run-{run_id}-") and fallback.endswith(".csv")
    assert csv.text.startswith("t,")


CONTROLS = ["\r", "\n", "\r\n", "\x00", "\t", "\x1b", "\x7f", "\x85", "\x9f"]


@pytest.mark.parametrize("control", CONTROLS)
def test_control_characters_in_a_name_are_422_naming_it(client: TestClient,
                                                         control: str) -> None:
    before = client.get("/api/runs").json()
    r = client.post("/api/runs", json={"scenario": {"name": f"a{control}b", **SHORT}})
    assert r.status_code == 422, r.text
    (entry,) = r.json()["detail"]
    assert entry["loc"] == ["body", "name"]
    assert f"U+{ord(control[0]):04X}" in entry["msg"] and "character 2" in entry["msg"]
    assert client.get("/api/runs").json() == before


def test_name_text_check_in_sim() -> None:
    assert text("name", "ok name é 🚗", 200) == "ok name é 🚗"
    for bad in ("", "x" * 201, 3, None):
        with pytest.raises(ParameterError, match="1 to 200 characters"):
            text("name", bad, 200)
    for code in [*range(0x20), 0x7F, *range(0x80, 0xA0)]:
        with pytest.raises(ParameterError, match=f"U\\+{code:04X} \\(a control character\\)"):
            text("name", f"ab{chr(code)}", 200)
    with pytest.raises(ParameterError, match="U\\+D800 \\(a lone surrogate\\)"):
        scenario_from_mapping({"name": "x\ud800"})


# ---- numbers and texts the model cannot hold


@pytest.mark.parametrize(("body", "loc"), [
    (f'{{"scenario": {{"duration_s": {BIG_INT}}}}}', ["body", "scenario", "duration_s"]),
    (f'{{"scenario": {{"road": {{"kind": "bump", "height_m": -{BIG_INT}}}}}}}',
     ["body", "scenario", "road", "height_m"]),
    (f'{{"scenario": {{"seed": 1{"0" * 5000}}}}}', ["body", "scenario", "seed"]),
    ('{"scenario": {"duration_s": 1e400}}', ["body", "scenario", "duration_s"]),
    ('{"scenario": {"name": "\\ud800"}}', ["body", "scenario", "name"]),
    ('{"scenario": {"name": "ok\\udfffok"}}', ["body", "scenario", "name"]),
    ('{"preset": "\\ud83d"}', ["body", "preset"]),
    ('{"scenario": {"\\ud800": 1}}', ["body", "scenario", "\\ud800"]),
    ('{"scenario": {"road": {"kind": "samples", "t_s": [0, 1], "zr_m": [0, 1e999]}}}',
     ["body", "scenario", "road", "zr_m", 1]),
])
def test_out_of_range_numbers_and_lone_surrogates_are_422(client: TestClient, body: str,
                                                           loc: list[Any]) -> None:
    r = post_raw(client, "/api/runs", body.encode())
    assert r.status_code == 422, r.text
    (entry,) = r.json()["detail"]
    assert entry["loc"] == loc
    assert len(r.content) < 600


def test_the_same_in_live_gains(client: TestClient) -> None:
    for body in (f'{{"force_pid": {{"kp": {BIG_INT}, "ki": 0, "kd": 0}}}}',
                 '{"lqr": {"weights": "\\ud800"}}', '{"lqr": {"K": [1, 2, 3, -1e309]}}'):
        r = post_raw(client, "/api/runs/1/gains", body.encode(), method="PATCH")
        assert r.status_code == 422, r.text
        assert r.json()["detail"][0]["loc"][:2] in (["body", "force_pid"], ["body", "lqr"])


def test_find_problem_walks_everything_in_order() -> None:
    assert find_problem({"a": [1, "é", {"b": None}], "c": 1.5}) is None
    assert find_problem({"a": [0, "x", "\ud800"], "b": "\udc00"}) == (
        ["a", 2], "character 1 of the text is a lone surrogate U+D800, which UTF-8 cannot hold")
    assert find_problem({"k\udc00": "\ud800"})[0] == ["k\\udc00"]  # type: ignore[index]
    with pytest.raises(HTTPException) as raised:
        loads(b'{"a": [0, "x", "\\ud800"], "b": "\\udc00"}')
    assert raised.value.status_code == 422
    assert raised.value.detail[0]["loc"] == ["body", "a", 2]
    assert raised.value.detail[0]["msg"].startswith("a[2]: character 1")
    deep = json.loads("[" * 900 + "]" * 900)
    assert find_problem(deep) is None
    assert loads(b'{"n": 12345678901234567890, "f": -2.5e300}') == {
        "n": 12345678901234567890, "f": -2.5e300}


@pytest.mark.parametrize(("body", "expected"), [
    (b'{"name": "NaN and Infinity, e+999"}', {"name": "NaN and Infinity, e+999"}),
    (b'{"name": "\\ud83d\\ude97"}', {"name": "🚗"}),
    ('{"name": "한국어 텍스트"}'.encode(), {"name": "한국어 텍스트"}),
    (b'{"n": 1' + b"0" * 150 + b"}", {"n": 10**150}),
    (b'{"x": 1.5e-300, "y": -1e308}', {"x": 1.5e-300, "y": -1e308}),
    (b'{"name": "\\\\ud800"}', {"name": "\\ud800"}),  # an escaped backslash, no surrogate
])
def test_false_alarms_of_the_fast_check_still_parse(body: bytes, expected: Any) -> None:
    assert loads(body) == expected


@pytest.mark.parametrize(("body", "loc"), [
    (b'{"m": 1' + b"0" * 249 + b'e99}', ["body", "m"]),  # 1e349: a mantissa and an exponent
    (b'{"r": "\xed\xa0\x80"}', ["body", "r"]),  # a surrogate as raw bytes
    (b'[0, "a", "\\ude97"]', ["body", 2]),  # a low half alone
    (b'{"a": [1, {"b": -Infinity}]}', ["body", "a", 1, "b"]),
])
def test_what_only_the_walk_names(body: bytes, loc: list[Any]) -> None:
    with pytest.raises(HTTPException) as raised:
        loads(body)
    assert raised.value.detail[0]["loc"] == loc


# ---- no echo


def test_a_422_never_echoes_a_huge_input(client: TestClient) -> None:
    huge = "x" * (7 * 1024 * 1024)
    cases = [
        {"scenario": {"name": huge, **SHORT}},
        {"scenario": {"name": [huge]}},
        {"scenario": {huge: 1}},
        {"scenario": {"road": {"kind": huge}}},
        {"preset": huge[:199] + "y"},
        {huge: 1},
        {"scenario": {"road": {"kind": "bump", "height_m": huge}}},
    ]
    for body in cases:
        r = client.post("/api/runs", json=body)
        assert r.status_code == 422, r.text[:300]
        assert len(r.content) < 2000, r.text[:300]
        for entry in r.json()["detail"]:
            assert all(len(str(p)) <= SHOWN_CHARS + 1 for p in entry["loc"])


def test_shown_cuts_any_value() -> None:
    assert shown("abc") == "'abc'"
    assert shown(1.5) == "1.5"
    for value in ("x" * 10_000, ["y" * 10_000] * 1000, {str(i): i for i in range(10_000)},
                  b"z" * 10_000, [[[[["deep"]]]]]):
        assert len(shown(value)) <= SHOWN_CHARS


# ---- Content-Disposition


@given(st.text())
def test_attachment_is_a_valid_header_for_any_name(name: str) -> None:
    value = attachment(name)
    value.encode("ascii")
    assert all(" " <= c <= "~" for c in value)
    if not any(0xD800 <= ord(c) <= 0xDFFF for c in name):
        assert filename_star(value) == name
    fallback = value.split('filename="', 1)[1].rsplit('"; filename*=', 1)[0]
    assert len(fallback) == len(name) and not set(fallback) & set('"\\%')


# ---- tokens of any printable characters


TOKENS = ["plain-token-0123456789", "a+b/c=d%e f;g\"h'i,j\\k", "ünïcödé-tökén-🚗-テスト",
          "%41%42%43%44%45%46%47%48", "ends-with-à-and-…-0123"]


@pytest.mark.parametrize("token", TOKENS)
def test_a_token_of_any_printable_characters_works_as_header_and_cookie(
        tmp_path: Path, token: str) -> None:
    with TestClient(create_app(Settings(data=tmp_path, token=token))) as c:
        assert c.get("/api/runs").status_code == 401
        header = b"Bearer " + token.encode("utf-8")
        r = c.get("/api/runs", headers=[(b"authorization", header)])
        assert r.status_code == 200, token
        page_cookie = quote(token, safe="-_.!~*'()")  # what encodeURIComponent gives
        assert c.get("/api/runs", headers={"cookie": f"quartercar_token={page_cookie}"}
                     ).status_code == 200
        with c.websocket_connect("/api/stream",
                                 headers={"cookie": f"quartercar_token={page_cookie}"}) as ws:
            assert ws.receive_json()["type"] == "hello"
        wrong = quote(token[:-1] + "?", safe="")
        assert c.get("/api/runs", headers={"cookie": f"quartercar_token={wrong}"}
                     ).status_code == 401


def test_token_ok_compares_bytes() -> None:
    token = "tök+/=%;\"' x-0123456789"
    raw_header = "Bearer " + token.encode("utf-8").decode("latin-1")  # as Starlette reads it
    assert token_ok(token, raw_header, None)
    assert not token_ok(token, "Bearer " + token, None)  # not UTF-8 on the wire: refused
    assert token_ok(token, None, quote(token))
    assert token_ok("plain-token-0123456789", None, "plain-token-0123456789")
    assert not token_ok(token, "Bearer wrong", quote(token))  # the header is the one checked
    assert not token_ok(token, None, "%ZZ" + quote(token))
    assert not token_ok(token, None, None)
    assert not token_ok(token, None, "Ā")  # a character no header byte makes
    assert token_ok(None, None, None)


def test_tokens_that_cannot_travel_are_refused_by_settings(tmp_path: Path) -> None:
    for bad in ("line\nbreak-0123456789", "tab\there-0123456789", " leading-0123456789",
                "trailing-0123456789 ", "nbsp\u00a0inside-0123456789"):
        assert token_problem(bad) is not None
        with pytest.raises(ValueError, match="token"):
            Settings(data=tmp_path, token=bad)
    for good in TOKENS:
        assert token_problem(good) is None
