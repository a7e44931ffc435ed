"""The web origin rules and the small holes against a real `quartercar serve` (uvicorn and h11
on loopback): what TestClient cannot show. A foreign Host or Origin, a cross-site form post
and a foreign WebSocket handshake are refused by the real server; a name with CR, LF or NUL
is a 422 on a connection that stays usable (it used to drop it); a Unicode name's CSV goes
out with a valid RFC 6266 header."""

from __future__ import annotations

from pathlib import Path
from urllib.parse import unquote

import httpx2 as httpx
import numpy as np
import pytest
from live_server import Server, serving
from rig_runs import module_server, wait_status
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from server.store import Store
from sim.simulator import COLUMNS

pytestmark = pytest.mark.slow

LONG = {"scenario": {"name": "held", "duration_s": 60.0,
                     "road": {"kind": "sine", "amplitude_m": 0.001, "frequency_hz": 1.0}}}
SHORT = {"duration_s": 0.2, "road": {"kind": "bump", "start_s": 0.05}}
# what Chromium sends for <form method=post action=http://127.0.0.1:PORT/...> on another site
CROSS_SITE_FORM = {"origin": "http://evil.example", "sec-fetch-site": "cross-site",
                   "sec-fetch-mode": "navigate", "sec-fetch-dest": "document",
                   "content-type": "application/x-www-form-urlencoded"}


server = module_server("origin")


def test_a_foreign_host_is_refused_by_the_real_server(server: Server) -> None:
    evil = {"host": "evil.example"}
    r = server.post("/api/runs", json={"preset": "bump-passive"}, headers=evil)
    assert r.status_code == 421
    assert "evil.example" in r.json()["detail"]
    assert server.get("/", headers=evil).status_code == 421
    assert server.get("/api/runs").json() == []
    with pytest.raises(InvalidStatus) as refused:
        connect(f"ws://127.0.0.1:{server.port}/api/stream", open_timeout=10,
                additional_headers={"host": "evil.example"})
    assert refused.value.response.status_code in (400, 421)  # one Host header or two


def test_a_foreign_page_can_neither_start_stop_tune_nor_listen(server: Server) -> None:
    evil = {"origin": "http://evil.example"}
    assert server.post("/api/runs", json={"preset": "bump-passive"},
                       headers=evil).status_code == 403
    assert server.post("/api/runs", data={"preset": "bump-passive"}).status_code == 415
    run_id = server.post("/api/runs", json=LONG).json()["id"]
    try:
        wait_status(server, run_id, {"running"})
        stop = server.post(f"/api/runs/{run_id}/stop", headers=CROSS_SITE_FORM)
        assert stop.status_code == 403
        estop = server.post("/api/estop", headers=CROSS_SITE_FORM)
        assert estop.status_code == 403
        gains = httpx.patch(f"{server.url}/api/runs/{run_id}/gains", timeout=10.0,
                            json={"skyhook": {"c_sky_Nspm": 1.0}}, headers=evil)
        assert gains.status_code == 403
        with pytest.raises(InvalidStatus) as refused:
            connect(f"ws://127.0.0.1:{server.port}/api/stream", origin="http://evil.example",
                    open_timeout=10)
        assert refused.value.response.status_code == 403
        assert server.get(f"/api/runs/{run_id}").json()["status"] == "running"
        own = f"http://127.0.0.1:{server.port}"
        with connect(f"ws://127.0.0.1:{server.port}/api/stream", origin=own,
                     open_timeout=10) as ws:
            assert '"hello"' in str(ws.recv(timeout=10))
    finally:
        assert server.post(f"/api/runs/{run_id}/stop").status_code == 200
    assert wait_status(server, run_id, {"stopped"})["status"] == "stopped"


def test_control_characters_in_a_name_are_422_and_the_connection_stays(server: Server) -> None:
    with httpx.Client(base_url=server.url, timeout=10.0) as client:
        for control in ("\r\n", "\n", "\r", "\x00", "\t", "\x85"):
            r = client.post("/api/runs", json={"scenario": {"name": f"a{control}b", **SHORT}})
            assert r.status_code == 422, r.text
            assert r.json()["detail"][0]["loc"] == ["body", "name"]
        assert client.get("/api/health").status_code == 200  # the same connection


def test_a_unicode_name_downloads_with_an_rfc_6266_header(server: Server) -> None:
    name = "🚗 テスト"
    r = server.post("/api/runs", json={"scenario": {"name": name, **SHORT}})
    assert r.status_code == 201, r.text
    run_id = r.json()["id"]
    wait_status(server, run_id, {"finished"})
    csv = server.get(f"/api/runs/{run_id}/csv")
    assert csv.status_code == 200
    disposition = csv.headers["content-disposition"]
    assert disposition.startswith(f'attachment; filename="run-{run_id}-')
    star = disposition.split("filename*=UTF-8''", 1)[1]
    assert unquote(star, errors="strict") == f"run-{run_id}-{name}.csv"
    assert csv.text.startswith("t,")


def test_out_of_range_integers_and_lone_surrogates_are_422(server: Server) -> None:
    for body in (b'{"scenario": {"duration_s": 1' + b"0" * 400 + b"}}",
                 b'{"scenario": {"name": "\\ud800"}}'):
        r = server.post("/api/runs", content=body, headers={"content-type": "application/json"})
        assert r.status_code == 422, r.text
        assert r.json()["detail"][0]["loc"][:2] == ["body", "scenario"]


def test_a_stored_name_with_cr_lf_nul_still_downloads(tmp_path: Path) -> None:
    """A run an earlier version stored under such a name: its CSV header is encoded, so the
    real server sends it (a raw CR/LF in a header made h11 drop the connection)."""
    data = tmp_path / "data"
    store = Store(data)
    name = "old\r\nSet-Cookie: x=1\x00🚗"
    run_id = store.create_run(name, {}, {}, list(COLUMNS), 1000.0, "fast")
    store.append_samples(run_id, 0, np.zeros((3, len(COLUMNS))))
    store.finish(run_id, "stopped")
    store.close()
    with serving(data) as server, httpx.Client(base_url=server.url, timeout=10.0) as client:
        csv = client.get(f"/api/runs/{run_id}/csv")
        assert csv.status_code == 200
        assert "set-cookie" not in csv.headers
        disposition = csv.headers["content-disposition"]
        assert unquote(disposition.split("filename*=UTF-8''", 1)[1]) == f"run-{run_id}-{name}.csv"
        assert len(csv.text.splitlines()) == 4
        assert client.get("/api/health").status_code == 200
