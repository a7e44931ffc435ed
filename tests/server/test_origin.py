"""server/origin.py: the pure check (every rule, every branch), then the middleware in the app
with TestClient: a foreign Host, Origin or content type is refused on every kind of route."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from hypothesis import given
from hypothesis import strategies as st
from starlette.testclient import WebSocketDenialResponse

from server.app import create_app
from server.origin import (
    LOOPBACK_HOSTS,
    OriginGuard,
    Policy,
    Refusal,
    check,
    normalise_host,
    parse_origin,
    split_host,
)
from server.settings import Settings

POLICY = Policy.build("127.0.0.1", ["rig.lab"], ["https://proxy.lab"])
JSON = ("content-type", "application/json")
BODY = ("content-length", "2")
WS_URL = "ws://127.0.0.1:8000/api/stream"


def run(method: str, *headers: tuple[str, str], path: str = "/api/runs",
        scheme: str = "http", websocket: bool = False,
        policy: Policy = POLICY) -> Refusal | None:
    return check(method, path, list(headers), policy, scheme=scheme, websocket=websocket)


# ---- parsing


@pytest.mark.parametrize(("value", "expected"), [
    ("localhost", ("localhost", None)),
    ("LocalHost:8000", ("localhost", 8000)),
    ("127.0.0.1:1", ("127.0.0.1", 1)),
    ("[::1]", ("[::1]", None)),
    ("[0:0:0:0:0:0:0:1]:65535", ("[::1]", 65535)),
    ("rig.lab.", ("rig.lab.", None)),
])
def test_split_host_normalises(value: str, expected: tuple[str, int | None]) -> None:
    assert split_host(value) == expected


@pytest.mark.parametrize("value", [
    "", ":80", "host:", "host:0", "host:65536", "host:8o", "host:-1", "host:٣",
    "user@host", "host/path", "[::1", "[nope]:80", "[::1]x", "::1", "a b", "ho\x00st",
    "host?x", "ho#st",
])
def test_split_host_refuses(value: str) -> None:
    with pytest.raises(ValueError):
        split_host(value)


def test_normalise_host_takes_bare_ipv6_and_refuses_a_port() -> None:
    assert normalise_host(" ::1 ") == "[::1]"
    assert normalise_host("Rig.Lab") == "rig.lab"
    assert normalise_host("fe80:0::1") == "[fe80::1]"
    with pytest.raises(ValueError, match="without a port"):
        normalise_host("rig.lab:8000")


@pytest.mark.parametrize(("value", "expected"), [
    ("http://localhost:8000", ("http", "localhost", 8000)),
    ("HTTPS://Rig.Lab", ("https", "rig.lab", 443)),
    ("http://[::1]", ("http", "[::1]", 80)),
])
def test_parse_origin(value: str, expected: tuple[str, str, int]) -> None:
    assert parse_origin(value) == expected


@pytest.mark.parametrize("value", ["null", "", "file://", "ftp://host", "http://",
                                   "http://host/path", "//host", "http://u@host",
                                   "chrome-extension://abc"])
def test_parse_origin_refuses(value: str) -> None:
    with pytest.raises(ValueError):
        parse_origin(value)


def test_policy_hosts_loopback_bound_and_configured() -> None:
    assert Policy.build().hosts == frozenset(LOOPBACK_HOSTS)
    assert Policy.build("0.0.0.0").hosts == frozenset(LOOPBACK_HOSTS)  # a wildcard is no name
    assert Policy.build("::").hosts == frozenset(LOOPBACK_HOSTS)
    assert "10.0.0.5" in Policy.build("10.0.0.5").hosts
    assert "[fe80::1]" in Policy.build("fe80::1").hosts
    assert POLICY.hosts == frozenset({*LOOPBACK_HOSTS, "rig.lab"})
    assert POLICY.origins == frozenset({("https", "proxy.lab", 443)})


# ---- rule 1: the Host


@pytest.mark.parametrize(("method", "websocket"), [
    ("GET", False), ("HEAD", False), ("POST", False), ("PATCH", False), ("GET", True)])
def test_a_foreign_host_is_refused_on_every_method(method: str, websocket: bool) -> None:
    r = run(method, ("host", "evil.example"), websocket=websocket)
    assert r is not None and r.status == 421
    assert "'evil.example'" in r.detail and "--allowed-host" in r.detail


@pytest.mark.parametrize("host", ["127.0.0.1", "127.0.0.1:8000", "localhost:1", "LOCALHOST",
                                  "[::1]:8000", "rig.lab", "rig.lab:443"])
def test_allowed_hosts_with_any_port(host: str) -> None:
    assert run("GET", ("host", host)) is None
    assert run("POST", ("host", host)) is None


@pytest.mark.parametrize("host", ["127.0.0.2", "localhost.", "rig.lab.evil.example",
                                  "evil.example:8000", "0.0.0.0:8000", "[::2]"])
def test_lookalike_hosts_are_refused(host: str) -> None:
    r = run("GET", ("host", host))
    assert r is not None and r.status == 421


def test_a_missing_malformed_or_repeated_host_is_400() -> None:
    for headers in ([], [("host", "")], [("host", "localhost:http")],
                    [("host", "localhost"), ("host", "evil.example")]):
        r = run("GET", *headers)
        assert r is not None and r.status == 400, headers


def test_a_huge_host_is_quoted_short() -> None:
    r = run("GET", ("host", "x" * 100_000))
    assert r is not None and r.status == 421 and len(r.detail) < 400


# ---- rule 2: the Origin


OWN = ("host", "127.0.0.1:8000")


@pytest.mark.parametrize("origin", [
    "http://127.0.0.1:8000", "http://localhost:8000", "http://[::1]:8000",
    "http://rig.lab:8000", "https://proxy.lab", "https://proxy.lab:443"])
def test_own_and_configured_origins_may_change_state(origin: str) -> None:
    for method in ("POST", "PATCH", "PUT", "DELETE"):
        assert run(method, OWN, ("origin", origin)) is None
    assert run("GET", OWN, ("origin", origin), websocket=True, scheme="ws") is None


@pytest.mark.parametrize("origin", [
    "http://evil.example", "http://evil.example:8000", "http://127.0.0.1:8001",
    "http://localhost", "https://127.0.0.1:8000", "http://proxy.lab", "https://proxy.lab:8443",
    "null", "", "garbage", "http://127.0.0.1:8000/path", "file://"])
def test_foreign_origins_may_not_change_state_nor_open_the_stream(origin: str) -> None:
    for method in ("POST", "PATCH", "PUT", "DELETE", "PROPFIND"):
        r = run(method, OWN, ("origin", origin))
        assert r is not None and r.status == 403, (method, origin)
    r = run("GET", OWN, ("origin", origin), websocket=True, scheme="ws")
    assert r is not None and r.status == 403
    assert run("GET", OWN, ("origin", origin)) is None  # reading pages is the Host rule's


def test_the_e_stop_refuses_a_foreign_origin_too() -> None:
    r = run("POST", OWN, ("origin", "http://evil.example"), path="/api/estop")
    assert r is not None and r.status == 403
    assert run("POST", OWN, path="/api/estop") is None
    assert run("POST", OWN, ("origin", "http://127.0.0.1:8000"), path="/api/estop") is None


def test_the_origin_port_defaults_to_the_scheme_s() -> None:
    assert run("POST", ("host", "localhost"), ("origin", "http://localhost:80")) is None
    assert run("POST", ("host", "localhost:80"), ("origin", "http://localhost")) is None
    assert run("POST", ("host", "localhost"), ("origin", "https://localhost"),
               scheme="https") is None
    assert run("GET", ("host", "localhost"), ("origin", "https://localhost:443"),
               scheme="wss", websocket=True) is None
    r = run("POST", ("host", "localhost"), ("origin", "https://localhost"))
    assert r is not None and r.status == 403  # an https page is not this http server


def test_a_missing_origin_passes_and_two_are_refused() -> None:
    assert run("POST", OWN) is None
    assert run("GET", OWN, websocket=True, scheme="ws") is None
    r = run("POST", OWN, ("origin", "http://127.0.0.1:8000"), ("origin", "http://127.0.0.1:8000"))
    assert r is not None and r.status == 400


@pytest.mark.parametrize(("site", "refused"), [
    ("cross-site", True), ("Cross-Site", True), ("same-site", False), ("same-origin", False),
    ("none", False)])
def test_sec_fetch_site_cross_site_is_refused(site: str, refused: bool) -> None:
    for websocket in (False, True):
        r = run("POST", OWN, ("sec-fetch-site", site), websocket=websocket)
        assert (r is not None and r.status == 403) is refused
    assert run("GET", OWN, ("sec-fetch-site", site)) is None  # a link from elsewhere: fine


# ---- rule 3: JSON only


@pytest.mark.parametrize("content_type", [
    "application/x-www-form-urlencoded", "multipart/form-data; boundary=x", "text/plain",
    "text/plain;charset=UTF-8", "application/json-seq", "application/merge-patch+json", ""])
def test_a_body_that_is_not_json_is_415(content_type: str) -> None:
    headers = [OWN, BODY] + ([("content-type", content_type)] if content_type else [])
    for method in ("POST", "PATCH", "PUT", "DELETE"):
        r = run(method, *headers)
        assert r is not None and r.status == 415, (method, content_type)
    r = run("POST", OWN, ("transfer-encoding", "chunked"), ("content-type", content_type))
    assert r is not None and r.status == 415


@pytest.mark.parametrize("content_type", ["application/json", "Application/JSON",
                                          "application/json; charset=utf-8"])
def test_json_bodies_pass(content_type: str) -> None:
    assert run("POST", OWN, BODY, ("content-type", content_type)) is None


def test_bodyless_requests_need_no_content_type() -> None:
    assert run("POST", OWN) is None
    assert run("POST", OWN, ("content-length", "0"), ("content-type", "text/plain")) is None


def test_the_e_stop_takes_any_body_from_a_local_client() -> None:
    for content_type in ("text/plain", "application/x-www-form-urlencoded"):
        assert run("POST", OWN, BODY, ("content-type", content_type), path="/api/estop") is None


def test_a_browser_s_cross_site_form_post_is_refused_with_any_one_header_missing() -> None:
    """What Chromium sends for an empty <form method=post> of another site aimed at
    /api/runs/1/stop or /api/estop (bodyless: only the Origin rule can catch it)."""
    form = [("origin", "http://evil.example"), ("sec-fetch-site", "cross-site"),
            ("sec-fetch-mode", "navigate"), ("sec-fetch-dest", "document"),
            ("content-type", "application/x-www-form-urlencoded"), ("content-length", "0")]
    for path in ("/api/runs/1/stop", "/api/estop", "/api/runs"):
        for kept in itertools.combinations(form, len(form) - 1):
            r = run("POST", OWN, *kept, path=path)
            assert r is not None and r.status == 403, (path, kept)


# ---- the middleware in the app


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    settings = Settings(data=tmp_path_factory.mktemp("data"), allowed_hosts=[])
    with TestClient(create_app(settings), base_url="http://127.0.0.1:8000") as c:
        yield c


def test_the_guard_is_the_outermost_middleware(tmp_path: Path) -> None:
    app = create_app(Settings(data=tmp_path, token="a-token-of-16-chars"))
    assert app.user_middleware[0].cls is OriginGuard


def test_the_app_refuses_a_foreign_host_everywhere(client: TestClient) -> None:
    evil = {"host": "evil.example"}
    r = client.post("/api/runs", json={"preset": "bump-passive"}, headers=evil)
    assert r.status_code == 421
    assert "evil.example" in r.json()["detail"]
    for path in ("/", "/js/api.js", "/api/health", "/api/runs", "/openapi.json", "/nope"):
        assert client.get(path, headers=evil).status_code == 421, path
    assert client.post("/api/estop", headers=evil).status_code == 421
    with pytest.raises(WebSocketDenialResponse) as denied, \
            client.websocket_connect(WS_URL, headers=evil):
        pass
    assert denied.value.status_code == 421
    assert client.get("/").status_code == 200
    assert client.get("/api/runs").status_code == 200
    assert client.get("/api/runs", headers={"host": "localhost:9"}).status_code == 200


def test_the_app_refuses_foreign_origins_on_changes_and_the_stream(client: TestClient) -> None:
    evil = {"origin": "http://evil.example"}
    before = client.get("/api/runs").json()
    assert client.post("/api/runs", json={"preset": "bump-passive"},
                       headers=evil).status_code == 403
    assert client.post("/api/runs/1/stop", headers=evil).status_code == 403
    assert client.patch("/api/runs/1/gains", json={"skyhook": {"c_sky_Nspm": 1}},
                        headers=evil).status_code == 403
    r = client.post("/api/estop", headers={"origin": "null"})
    assert r.status_code == 403 and "'null'" in r.json()["detail"]
    with pytest.raises(WebSocketDenialResponse) as denied, \
            client.websocket_connect(WS_URL, headers=evil):
        pass
    assert denied.value.status_code == 403
    assert client.get("/api/runs").json() == before  # nothing was started
    own = {"origin": "http://127.0.0.1:8000"}
    assert client.post("/api/estop", headers=own).json()["status"] == "idle"
    with client.websocket_connect(WS_URL, headers=own) as ws:
        assert ws.receive_json()["type"] == "hello"


def test_the_app_takes_json_only(client: TestClient) -> None:
    form = client.post("/api/runs", data={"preset": "bump-passive"})
    assert form.status_code == 415
    assert "application/json" in form.json()["detail"]
    text = client.post("/api/runs", content=b'{"preset": "bump-passive"}',
                       headers={"content-type": "text/plain"})
    assert text.status_code == 415
    bare = client.post("/api/runs", content=b'{"preset": "bump-passive"}',
                       headers={"content-type": ""})
    assert bare.status_code == 415
    assert client.post("/api/runs/1/stop", content=b"x=1", headers={
        "content-type": "application/x-www-form-urlencoded"}).status_code == 415
    assert client.post("/api/estop", content=b"x=1", headers={
        "content-type": "application/x-www-form-urlencoded"}).status_code == 200
    assert client.post("/api/runs/999/stop").status_code == 404  # bodyless: the route answers


def test_a_refused_handshake_without_the_http_response_extension_is_closed() -> None:
    """The fallback for a server without "websocket.http.response": close before accept."""
    import asyncio

    sent: list[dict[str, object]] = []

    async def app(scope: object, receive: object, send: object) -> None:
        raise AssertionError("the app must not run")

    async def receive() -> dict[str, object]:
        return {"type": "websocket.connect"}

    async def send(message: dict[str, object]) -> None:
        sent.append(message)

    scope = {"type": "websocket", "path": "/api/stream", "scheme": "ws",
             "headers": [(b"host", b"127.0.0.1"), (b"origin", b"http://evil.example")]}
    asyncio.run(OriginGuard(app, POLICY)(scope, receive, send))  # type: ignore[arg-type]
    assert [m["type"] for m in sent] == ["websocket.close"]
    assert sent[0]["code"] == 4403


def test_settings_refuse_bad_hosts_and_origins(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="without a port"):
        Settings(data=tmp_path, allowed_hosts=["rig.lab:8000"])
    with pytest.raises(ValueError, match="is not an origin"):
        Settings(data=tmp_path, allowed_origins=["null"])
    s = Settings(data=tmp_path, allowed_hosts="Rig.Lab, ::1", allowed_origins="https://rig.lab")
    assert (s.allowed_hosts, s.allowed_origins) == (["rig.lab", "[::1]"], ["https://rig.lab"])


HEADER_NAMES = st.sampled_from(["host", "origin", "content-type", "content-length",
                                "sec-fetch-site", "transfer-encoding", "cookie"])
HEADER_VALUES = st.one_of(
    st.sampled_from(["127.0.0.1:8000", "localhost", "evil.example", "http://evil.example",
                     "http://127.0.0.1:8000", "null", "cross-site", "same-origin",
                     "application/json", "text/plain", "0", "12", "chunked", ""]),
    st.text(max_size=40))


@given(method=st.sampled_from(["GET", "HEAD", "OPTIONS", "POST", "PATCH", "PUT", "DELETE"]),
       path=st.sampled_from(["/", "/api/runs", "/api/estop", "/api/runs/1/stop"]),
       headers=st.lists(st.tuples(HEADER_NAMES, HEADER_VALUES), max_size=8),
       websocket=st.booleans())
def test_check_is_total_and_never_lets_a_foreign_origin_change_state(
        method: str, path: str, headers: list[tuple[str, str]], websocket: bool) -> None:
    r = check(method, path, headers, POLICY, websocket=websocket)
    assert r is None or r.status in (400, 403, 415, 421)
    origins = [v for n, v in headers if n == "origin"]
    hosts = [v for n, v in headers if n == "host"]
    if r is None:
        assert len(hosts) == 1
        assert split_host(hosts[0])[0] in POLICY.hosts
        if websocket or method not in ("GET", "HEAD", "OPTIONS"):
            assert len(origins) <= 1
            sites = [v.strip().lower() for n, v in headers if n == "sec-fetch-site"]
            assert "cross-site" not in sites
            if origins:
                given_origin = parse_origin(origins[0])  # a refused one would raise
                port = split_host(hosts[0])[1] or 80
                assert given_origin in POLICY.origins or (
                    given_origin[0] == "http" and given_origin[1] in POLICY.hosts
                    and given_origin[2] == port)


def test_every_refusal_status_is_in_the_docs() -> None:
    root = Path(__file__).resolve().parents[2]
    api = (root / "docs" / "api.md").read_text(encoding="utf-8")
    safety = (root / "docs" / "safety.md").read_text(encoding="utf-8")
    for status in (400, 403, 415, 421):
        assert f"\n| {status} |" in api, f"docs/api.md's error table lacks {status}"
        assert str(status) in safety.split("## Web origins, hosts and tokens", 1)[1]
    for setting in ("allowed_hosts", "allowed_origins", "--allowed-host", "--allowed-origin"):
        assert setting in safety, setting
